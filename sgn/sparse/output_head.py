"""The 1:1 output head in one pass: trilinear x2 (align_corners) + LayerNorm + Linear (SPEC §8.3).

``upsample_head(x, ...)`` maps channels-last features ``x [B, X, Y, Z, C]`` to logits
``[B, 2X, 2Y, 2Z, K]`` with the extension's ``upsample_head`` kernel, which never holds the
upsampled or the normalised grid (two ``[B, 2X, 2Y, 2Z, C]`` temporaries of the op-by-op
form: 2 x 537 MB on SGN-L). Its backward recomputes the op-by-op form from ``x`` and
differentiates that, so a training graph keeps only ``x`` and the gradients are the op-by-op
form's. Inputs the kernel does not take (half precision, autocast, mixed dtypes) run the
op-by-op form directly.
"""

from __future__ import annotations

import torch

from sgn.sparse import ops, reference


class _UpsampleHeadFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, norm_weight, norm_bias, weight, bias, eps):
        ctx.save_for_backward(x, norm_weight, norm_bias, weight, bias)
        ctx.eps = eps
        return ops.upsample_head(x, norm_weight, norm_bias, weight, bias, eps)

    @staticmethod
    def backward(ctx, grad):
        need = ctx.needs_input_grad[:5]
        inputs = [t.detach().requires_grad_(n) for t, n in zip(ctx.saved_tensors, need)]
        with torch.enable_grad():
            out = reference.upsample_head(*inputs, ctx.eps)
        grads = iter(torch.autograd.grad(out, [t for t, n in zip(inputs, need) if n], grad))
        return (*[next(grads) if n else None for n in need], None)


def _fusable(x: torch.Tensor, params: tuple[torch.Tensor | None, ...]) -> bool:
    return (x.dim() == 5 and x.dtype in (torch.float32, torch.float64)
            and all(p is not None and p.dtype == x.dtype and p.device == x.device for p in params)
            and not torch.is_autocast_enabled(x.device.type))


def upsample_head(x: torch.Tensor, norm_weight: torch.Tensor, norm_bias: torch.Tensor, weight: torch.Tensor,
                  bias: torch.Tensor | None, eps: float = 1e-5) -> torch.Tensor:
    """``Linear(LayerNorm(trilinear_x2(x)))``: x [B, X, Y, Z, C] -> [B, 2X, 2Y, 2Z, K] (contiguous).

    ``norm_weight``, ``norm_bias`` [C] and ``eps`` are the LayerNorm's, ``weight`` [K, C] and
    ``bias`` [K] the Linear's; the upsampling is ``F.interpolate(scale_factor=2,
    mode="trilinear", align_corners=True)`` over (X, Y, Z).
    """
    params = (norm_weight, norm_bias, weight, bias)
    if not _fusable(x, params):
        return reference.upsample_head(x, norm_weight, norm_bias, weight, bias, eps)
    return _UpsampleHeadFn.apply(x.contiguous(), *params, float(eps))
