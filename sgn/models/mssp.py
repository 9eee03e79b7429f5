"""Multi-scale semantic propagation: anisotropic MPAC blocks, ASPP and SDB (SPEC §8.1, §8.2).

The dense blocks follow the reference (``Conv3d`` with (1,1,k), (1,k,1), (k,1,1) kernels).
``SparseMPAC`` is the same block on a sparse tensor, built on ``SubMConv3d`` with
anisotropic kernels; on the active sites of a fully active tensor it equals ``MPAC``, and
it loads ``MPAC``'s state dict through :meth:`SparseMPAC.from_dense`.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


def conv1x1(x: torch.Tensor, conv: nn.Conv3d, channels_last: bool = False) -> torch.Tensor:
    """``conv`` (1x1x1, stride 1) of a contiguous ``[B, Cin, X, Y, Z]`` as a matrix product per
    sample, ``W @ x`` (as fast as torch's CPU conv3d, which takes its slow path here), or with
    ``channels_last`` the output in channels-last 3D memory format written directly, ``x^T @ W^T``
    (1.7x faster than the conv plus a copy to channels last). Other layouts run ``conv``."""
    B, C, X, Y, Z = x.shape
    if not x.is_contiguous() or conv.kernel_size != (1, 1, 1) or conv.stride != (1, 1, 1) or conv.padding != (0, 0, 0):
        out = conv(x)
        return out.contiguous(memory_format=torch.channels_last_3d) if channels_last else out
    w = conv.weight.view(conv.out_channels, C)
    flat = x.view(B, C, X * Y * Z)
    if channels_last:
        outs = [F.linear(flat[b].t(), w, conv.bias) for b in range(B)]  # [S, Cout] each
        return _stack(outs).view(B, X, Y, Z, -1).permute(0, 4, 1, 2, 3)
    outs = [torch.mm(w, flat[b]) if conv.bias is None else torch.addmm(conv.bias[:, None], w, flat[b])
            for b in range(B)]
    return _stack(outs).view(B, -1, X, Y, Z)


def _stack(ts: list[torch.Tensor]) -> torch.Tensor:
    return ts[0].unsqueeze(0) if len(ts) == 1 else torch.stack(ts)


class MPAC(nn.Module):
    """Mixture of anisotropic convolutions with residual (SPEC §8.1 step 2); ``[B,c,X,Y,Z]`` -> same."""

    def __init__(self, channels: int, kernels: Sequence[int] = (3, 5, 7)):
        super().__init__()
        self.channels = channels
        self.kernels = tuple(kernels)
        n = len(self.kernels)
        c = channels
        self.conv_mx = nn.Conv3d(c, 3 * n, 1, bias=False)
        self.conv_1x1xk = nn.ModuleList(nn.Conv3d(c, c, (1, 1, k), padding=(0, 0, k // 2)) for k in self.kernels)
        self.conv_1xkx1 = nn.ModuleList(nn.Conv3d(c, c, (1, k, 1), padding=(0, k // 2, 0)) for k in self.kernels)
        self.conv_kx1x1 = nn.ModuleList(nn.Conv3d(c, c, (k, 1, 1), padding=(k // 2, 0, 0)) for k in self.kernels)

    # (group of the mixer, the convs, the kernel's axis in the weight [out, in, kx, ky, kz])
    def _stages(self):
        return ((2, self.conv_1x1xk, 4), (1, self.conv_1xkx1, 3), (0, self.conv_kx1x1, 2))

    def _fused(self, convs: nn.ModuleList, axis: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The n convs along one axis as one conv: kernels zero-padded to the largest, stacked on out."""
        kmax = max(self.kernels)
        weights = []
        for k, conv in zip(self.kernels, convs):
            pad = [0] * 6  # F.pad runs from the last dim: (kz, ky, kx)
            p = (kmax - k) // 2
            pad[2 * (4 - axis)] = pad[2 * (4 - axis) + 1] = p
            weights.append(F.pad(conv.weight, pad))
        return torch.cat(weights, 0), torch.cat([conv.bias for conv in convs])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, c, X, Y, Z] -> [B, c, X, Y, Z].

        The n convs of a stage share their input, so they run as one conv with n*c outputs
        (kernels zero-padded to the largest): one pass over the volume instead of n, 1.7x
        faster on CPU for the same result.
        """
        B, _, X, Y, Z = x.shape
        n = len(self.kernels)
        w = torch.softmax(conv1x1(x, self.conv_mx).view(B, 3, n, 1, X, Y, Z), dim=2)  # group g, kernel i
        y = x
        for group, convs, axis in self._stages():
            weight, bias = self._fused(convs, axis)
            p = max(self.kernels) // 2
            if axis == 2:
                # (k,1,1) along X: torch's CPU conv3d takes its slow unfold path for this shape (9 GFLOP/s
                # against 20+ for the other two axes); the same conv as a 2D (k,1) conv over [X, Y*Z] is fast
                out = F.conv2d(y.reshape(B, -1, X, Y * Z), weight.flatten(3), bias, 1, (p, 0))
            else:
                out = F.conv3d(y, weight, bias, 1, (0, p, 0) if axis == 3 else (0, 0, p))
            # sum_i w_i * relu(out_i), in place: one pass per kernel instead of a broadcast product
            # of all n and a reduction over it (the elementwise work was 40 % of MPAC's time)
            out = out.view(B, n, self.channels, X, Y, Z).relu_()
            wg = w[:, group]
            y = out[:, 0] * wg[:, 0]
            for i in range(1, n):
                y = y.addcmul_(out[:, i], wg[:, i])
        return (y + x).relu_()


class ASPP(nn.Module):
    """1x1 reduce to c/2, three dilated 3x3x3 branches (1, 2, 4), 1x1 fusion + ReLU; ``[B,c,...]`` -> same."""

    def __init__(self, channels: int, dilations: Sequence[int] = (1, 2, 4)):
        super().__init__()
        c = channels // 2
        self.dilations = tuple(dilations)
        self.reduce = nn.Conv3d(channels, c, 1)
        for d in self.dilations:
            setattr(self, f"aspp_{d}", nn.Conv3d(c, c, 3, padding=d, dilation=d))
        self.fusion = nn.Conv3d(c * len(self.dilations), channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, c, X, Y, Z] -> [B, c, X, Y, Z] (channels-last 3D memory format: the output head
        reads it so)."""
        r = conv1x1(x, self.reduce)
        branches = [getattr(self, f"aspp_{d}")(r) for d in self.dilations]
        return conv1x1(torch.cat(branches, 1), self.fusion, channels_last=True).relu_()


class SDB(nn.Module):
    """SDB(c_in -> c, depth): conv_in 3x3x3, ``depth`` MPAC blocks, ASPP (SPEC §8.1)."""

    def __init__(self, in_channels: int, channels: int, depth: int = 3, kernels: Sequence[int] = (3, 5, 7)):
        super().__init__()
        self.conv_in = nn.Conv3d(in_channels, channels, 3, padding=1)
        self.diffusion = nn.Sequential(*[MPAC(channels, kernels) for _ in range(depth)])
        self.aspp = ASPP(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, c_in, X, Y, Z] -> [B, c, X, Y, Z]. A channels-last input (the model's
        aggregation gives one: oneDNN's 3x3x3 conv is faster on it) leaves conv_in channels
        last; the MPAC blocks take it contiguous."""
        return self.aspp(self.diffusion(self.conv_in(x).contiguous()))


class SparseMPAC(nn.Module):
    """MPAC on a sparse tensor: the nine directional convs are anisotropic ``SubMConv3d``.

    Submanifold convs only read active neighbours, so on a tensor whose active set is the
    whole grid this equals the dense :class:`MPAC` (zero padding = absent sites).
    """

    def __init__(self, channels: int, kernels: Sequence[int] = (3, 5, 7), indice_key: str | None = None):
        super().__init__()
        from sgn.sparse import SubMConv3d

        self.channels = channels
        self.kernels = tuple(kernels)
        c = channels
        self.conv_mx = nn.Linear(c, 3 * len(self.kernels), bias=False)
        key = indice_key or "mpac"
        self.conv_1x1xk = nn.ModuleList(SubMConv3d(c, c, (1, 1, k), indice_key=f"{key}_z{k}") for k in self.kernels)
        self.conv_1xkx1 = nn.ModuleList(SubMConv3d(c, c, (1, k, 1), indice_key=f"{key}_y{k}") for k in self.kernels)
        self.conv_kx1x1 = nn.ModuleList(SubMConv3d(c, c, (k, 1, 1), indice_key=f"{key}_x{k}") for k in self.kernels)

    def forward(self, x):
        """x: SparseTensor with [N, c] features -> SparseTensor with [N, c] features, same sites."""
        n = len(self.kernels)
        feats = x.features
        w = torch.softmax(self.conv_mx(feats).view(-1, 3, n), dim=2)  # [N, group, kernel]
        y = x
        for group, convs in ((2, self.conv_1x1xk), (1, self.conv_1xkx1), (0, self.conv_kx1x1)):
            acc = None
            for i, conv in enumerate(convs):
                term = w[:, group, i : i + 1] * F.relu(conv(y).features)
                acc = term if acc is None else acc + term
            y = x.replace_features(acc)
        return x.replace_features(F.relu(y.features + feats))

    @classmethod
    def from_dense(cls, dense: MPAC) -> "SparseMPAC":
        """A SparseMPAC with the weights of a dense MPAC (kernel layout [out, kx, ky, kz, in])."""
        m = cls(dense.channels, dense.kernels)
        with torch.no_grad():
            m.conv_mx.weight.copy_(dense.conv_mx.weight.flatten(1))
            for name in ("conv_1x1xk", "conv_1xkx1", "conv_kx1x1"):
                for sp, dn in zip(getattr(m, name), getattr(dense, name)):
                    sp.weight.copy_(dn.weight.permute(0, 2, 3, 4, 1))
                    sp.bias.copy_(dn.bias)
        return m
