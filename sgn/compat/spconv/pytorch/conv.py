"""``spconv.pytorch.conv``: spconv 2.x's conv layers, with its signatures, defaults, weight layout
``[out, *kernel_size, in]`` (KRSC), initialisation, output-size rules and ``indice_key`` rules,
computing with sgn.sparse's kernels.

spconv's rules, kept here: a submanifold conv with an ``indice_key`` that its input already has
reuses that map (same kernel size, dilation, spatial shape and site count, else ``ValueError``); a
strided / transposed conv may not reuse a key; an inverse conv finds its strided conv (or
transposed conv, or pool) by key and restores that layer's input sites; a key is set once per
tensor lineage. A layer whose kernel has one tap (and, unless submanifold, stride 1) is a plain
matrix product with spconv 2.x's reading of that weight (``weight.view(in, out)``), so spconv
checkpoints give spconv's outputs there too.
"""

from __future__ import annotations

import math
from typing import List, Optional, Tuple, Union

import torch
from torch import nn
from torch.nn import init

from sgn.compat.spconv.core import ConvAlgo
from sgn.compat.spconv.errors import require, unsupported
from sgn.compat.spconv.pytorch import ops
from sgn.compat.spconv.pytorch.core import IndiceData, SparseConvTensor, assume_sites, expand_nd
from sgn.compat.spconv.pytorch.modules import SparseModule
from sgn.sparse.conv import conv_with_map, eager_under_dynamo
from sgn.sparse.geometry import lift
from sgn.sparse.kernel_maps import strided_kernel_map, subm_kernel_map

IntList = Union[int, List[int], Tuple[int, ...]]
_MAX_NUM_VOXELS_DURING_TRAINING = "max_num_voxels_during_training"


def _no_activation(act_type) -> bool:
    return act_type is None or getattr(act_type, "name", str(act_type)).split(".")[-1] in ("None_", "None")


class SparseConvolution(SparseModule):
    """spconv's ``SparseConvolution``: the one class behind every conv layer below."""

    __constants__ = ["stride", "padding", "dilation", "groups", "bias", "subm", "inverse", "transposed",
                     "output_padding"]
    is_sparse_convolution = True  # (modules.is_sparse_conv)

    def __init__(self, ndim: int, in_channels: int, out_channels: int, kernel_size: IntList = 3, stride: IntList = 1,
                 padding: IntList = 0, dilation: IntList = 1, groups: int = 1, bias: bool = True, subm: bool = False,
                 output_padding: IntList = 0, transposed: bool = False, inverse: bool = False,
                 indice_key: Optional[str] = None, algo: Optional[ConvAlgo] = None, fp32_accum: Optional[bool] = None,
                 record_voxel_count: bool = False, act_type=None, act_alpha: float = 0, act_beta: float = 0,
                 large_kernel_fast_algo: bool = False, name=None, device=None, dtype=None):
        super().__init__(name=name)
        if ndim > 3:
            raise unsupported(f"{ndim}D convolution (SparseConv{ndim}d and co.; 1D-3D are supported)")
        # spconv 2.3 asserts this too (its message); grouped convs exist in neither
        require(groups == 1, f"don't support groups for now (groups={groups}: neither spconv 2.3 nor sgn has grouped "
                             "sparse convolution)")
        if not _no_activation(act_type):
            raise unsupported("fused activations (act_type)")
        self.ndim = ndim
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = expand_nd(ndim, kernel_size)
        self.stride = expand_nd(ndim, stride)
        self.padding = expand_nd(ndim, padding)
        self.dilation = expand_nd(ndim, dilation)
        self.output_padding = expand_nd(ndim, output_padding)
        kv = math.prod(self.kernel_size)
        self.conv1x1 = kv == 1 and (subm or math.prod(self.stride) == 1)
        if self.conv1x1 and not subm:
            require(self.padding == [0] * ndim, "padding must be zero for 1x1 conv (k=1,s=1)")
        self.groups = groups
        self.subm = subm
        self.transposed = transposed
        self.inverse = inverse
        self.indice_key = indice_key
        self.algo = ConvAlgo.Native if algo is None else algo  # accepted; sgn picks its own kernels
        self.fp32_accum = fp32_accum
        self.record_voxel_count = record_voxel_count
        self.act_type, self.act_alpha, self.act_beta = act_type, act_alpha, act_beta
        self.large_kernel_fast_algo = large_kernel_fast_algo
        factory = {"device": device, "dtype": dtype}
        if record_voxel_count and not subm and not inverse:
            self.register_buffer(_MAX_NUM_VOXELS_DURING_TRAINING, torch.zeros(1, dtype=torch.int32, device=device))
        self.weight = nn.Parameter(torch.zeros(out_channels, *self.kernel_size, in_channels, **factory))
        if bias:
            self.bias = nn.Parameter(torch.zeros(out_channels, **factory))
        else:
            self.register_parameter("bias", None)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # spconv's: kaiming-uniform (a = sqrt(5)) over fan_in = in * prod(kernel_size), bias U(+-1/sqrt(fan_in))
        fan_in = self.in_channels * math.prod(self.kernel_size)
        gain = init.calculate_gain("leaky_relu", math.sqrt(5))
        bound = math.sqrt(3.0) * gain / math.sqrt(fan_in)
        with torch.no_grad():
            self.weight.uniform_(-bound, bound)
            if self.bias is not None:
                self.bias.uniform_(-1 / math.sqrt(fan_in), 1 / math.sqrt(fan_in))

    def is_inverseable(self) -> bool:
        return self.indice_key is not None and not self.subm

    def get_max_num_voxels(self) -> Optional[torch.Tensor]:
        return getattr(self, _MAX_NUM_VOXELS_DURING_TRAINING, None)

    def extra_repr(self) -> str:
        s = (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, stride={self.stride}, "
             f"padding={self.padding}, dilation={self.dilation}, output_padding={self.output_padding}")
        if self.bias is None:
            s += ", bias=False"
        return s + f", algo={self.algo}"

    def _out_spatial_shape(self, spatial_shape: List[int]) -> List[int]:
        if self.subm:
            return list(spatial_shape)
        if self.transposed:
            return ops.get_deconv_output_size(spatial_shape, self.kernel_size, self.stride, self.padding,
                                              self.dilation, self.output_padding)
        return ops.get_conv_output_size(spatial_shape, self.kernel_size, self.stride, self.padding, self.dilation)

    @eager_under_dynamo  # torch.compile steps over the map cache; torch.export traces it
    def forward(self, input: SparseConvTensor, add_input: Optional[SparseConvTensor] = None) -> SparseConvTensor:
        require(isinstance(input, SparseConvTensor), f"expected a SparseConvTensor, got {type(input).__name__}")
        require(len(input.spatial_shape) == self.ndim,
                f"{type(self).__name__} expects a {self.ndim}D tensor, got spatial_shape {input.spatial_shape}")
        require(input.features.shape[1] == self.in_channels,
                f"channel size mismatch: input has {input.features.shape[1]} channels, "
                f"the layer {self.in_channels}")
        out_spatial_shape = self._out_spatial_shape(input.spatial_shape)
        if self.conv1x1:
            # spconv 2.x reads this weight as weight.view(in, out)
            features = torch.mm(input.features, self.weight.reshape(self.in_channels, self.out_channels))
            if self.bias is not None:
                features = features + self.bias
            out = input.replace_feature(features)
            out.spatial_shape = out_spatial_shape
            return _add(out, add_input)
        x = input.as_sparse_tensor()
        indice_dict = input.indice_dict.copy()
        datas = input.find_indice_pair(self.indice_key)
        k, s, p, d = (lift(v, f) for v, f in ((self.kernel_size, 1), (self.stride, 1), (self.padding, 0),
                                              (self.dilation, 1)))
        if self.inverse:
            require(self.indice_key is not None and datas is not None,
                    f"{type(self).__name__}: no conv with indice_key {self.indice_key!r} ran on an ancestor "
                    "of this tensor")
            require(not datas.is_subm, "inverse conv can only be used with standard conv and pool ops.")
            self._check_inverse_reuse_valid(input, datas)
            rec = datas.record
            y = x.derive(conv_with_map(x.features, self._weight_kio(), self.bias, rec.kmap.reversed()),
                         rec.in_coords, rec.in_shape, rec.in_token)
        elif datas is not None:
            require(self.subm and datas.is_subm, "only support reuse subm indices")
            self._check_subm_reuse_valid(input, datas)
            y = x.derive(conv_with_map(x.features, self._weight_kio(), self.bias, datas.kmap))
        elif self.subm:
            kmap = subm_kernel_map(x, k, d)
            y = x.derive(conv_with_map(x.features, self._weight_kio(), self.bias, kmap))
            self._record(indice_dict, input, input.indices, out_spatial_shape, kmap=kmap)
        else:
            rec = assume_sites(strided_kernel_map(x, k, s, p, d, output_padding=lift(self.output_padding, 0)
                                                  if self.transposed else None, out_shape=out_spatial_shape))
            y = x.derive(conv_with_map(x.features, self._weight_kio(), self.bias, rec.kmap), rec.out_coords,
                         rec.out_shape, rec.out_token)
            if self.record_voxel_count:
                buf = getattr(self, _MAX_NUM_VOXELS_DURING_TRAINING)
                buf.fill_(max(int(buf.item()), y.num_sites))
            self._record(indice_dict, input, None, out_spatial_shape, record=rec, out=y)
        return _add(input._from_sparse(y, indice_dict), add_input)

    def _weight_kio(self) -> torch.Tensor:
        """``[out, *k, in]`` -> ``[K, in, out]`` (differentiable)."""
        w = self.weight
        return w.reshape(w.shape[0], -1, w.shape[-1]).permute(1, 2, 0)

    def _record(self, indice_dict: dict, input: SparseConvTensor, out_indices, out_spatial_shape, kmap=None,
                record=None, out=None) -> None:
        if self.indice_key is None:
            return
        require(self.indice_key not in indice_dict,
                f"your indice key {self.indice_key} already exists in this sparse tensor.")
        if out_indices is None:
            out_indices = out.coords.contiguous()
        indice_dict[self.indice_key] = IndiceData(out_indices, input.indices, input.spatial_shape, out_spatial_shape,
                                                  self.subm, self.algo, self.kernel_size, self.stride,
                                                  self.dilation, self.padding, kmap=kmap, record=record)

    def _check_subm_reuse_valid(self, inp: SparseConvTensor, datas: IndiceData) -> None:
        _check_reuse("subm", [("kernel size", datas.ksize, self.kernel_size, "this layer"),
                              ("dilation", datas.dilation, self.dilation, "this layer"),
                              ("spatial structure", datas.spatial_shape, inp.spatial_shape, "input"),
                              ("num of indices", datas.indices.shape[0], inp.indices.shape[0], "input")])

    def _check_inverse_reuse_valid(self, inp: SparseConvTensor, datas: IndiceData) -> None:
        _check_reuse("Inverse", [("kernel size", datas.ksize, self.kernel_size, "this layer"),
                                 ("spatial structure (spatial shape)", datas.out_spatial_shape, inp.spatial_shape,
                                  "input"),
                                 ("num of indices", datas.out_indices.shape[0], inp.indices.shape[0], "input")])


def _check_reuse(kind: str, checks) -> None:
    """spconv's reuse checks: each (what, expected, got, whose) must agree, else its ValueError."""
    for what, expected, got, whose in checks:
        if expected != got:
            raise ValueError(f"{kind} with same indice_key must have same {what}, expect {expected}, {whose} {got}")


def _add(out: SparseConvTensor, add_input: Optional[SparseConvTensor]) -> SparseConvTensor:
    return out if add_input is None else out.replace_feature(out.features + add_input.features)


def _conv(ndim: int, name: str, **fixed):
    """A layer class of spconv's: ``(in, out, kernel_size, stride=1, padding=0, dilation=1, groups=1,
    bias=True, indice_key=None, algo=None, ...)``."""

    def __init__(self, in_channels, out_channels, kernel_size, stride=1, padding=0, dilation=1, groups=1, bias=True,
                 indice_key=None, algo: Optional[ConvAlgo] = None, fp32_accum: Optional[bool] = None,
                 record_voxel_count: bool = False, large_kernel_fast_algo: bool = False, name=None):
        SparseConvolution.__init__(self, ndim, in_channels, out_channels, kernel_size, stride, padding, dilation,
                                   groups, bias, indice_key=indice_key, algo=algo, fp32_accum=fp32_accum,
                                   record_voxel_count=record_voxel_count and not fixed.get("subm", False),
                                   large_kernel_fast_algo=large_kernel_fast_algo, name=name, **fixed)

    return type(name, (SparseConvolution,), {"__init__": __init__, "__module__": __name__})


def _inverse(ndim: int, name: str):
    """spconv's inverse conv: ``(in, out, kernel_size, indice_key, bias=True, algo=None, ...)``."""

    def __init__(self, in_channels, out_channels, kernel_size, indice_key, bias=True,
                 algo: Optional[ConvAlgo] = None, fp32_accum: Optional[bool] = None,
                 large_kernel_fast_algo: bool = False, name=None):
        SparseConvolution.__init__(self, ndim, in_channels, out_channels, kernel_size, bias=bias, inverse=True,
                                   indice_key=indice_key, algo=algo, fp32_accum=fp32_accum,
                                   large_kernel_fast_algo=large_kernel_fast_algo, name=name)

    return type(name, (SparseConvolution,), {"__init__": __init__, "__module__": __name__})


SparseConv1d = _conv(1, "SparseConv1d")
SparseConv2d = _conv(2, "SparseConv2d")
SparseConv3d = _conv(3, "SparseConv3d")
SparseConv4d = _conv(4, "SparseConv4d")
SubMConv1d = _conv(1, "SubMConv1d", subm=True)
SubMConv2d = _conv(2, "SubMConv2d", subm=True)
SubMConv3d = _conv(3, "SubMConv3d", subm=True)
SubMConv4d = _conv(4, "SubMConv4d", subm=True)
SparseConvTranspose1d = _conv(1, "SparseConvTranspose1d", transposed=True)
SparseConvTranspose2d = _conv(2, "SparseConvTranspose2d", transposed=True)
SparseConvTranspose3d = _conv(3, "SparseConvTranspose3d", transposed=True)
SparseConvTranspose4d = _conv(4, "SparseConvTranspose4d", transposed=True)
SparseInverseConv1d = _inverse(1, "SparseInverseConv1d")
SparseInverseConv2d = _inverse(2, "SparseInverseConv2d")
SparseInverseConv3d = _inverse(3, "SparseInverseConv3d")
SparseInverseConv4d = _inverse(4, "SparseInverseConv4d")
