"""``spconv.pytorch.modules``: ``SparseModule``, ``SparseSequential`` and the feature-wise
wrappers, with spconv's semantics: in a ``SparseSequential`` a ``SparseModule`` gets the tensor,
any other module the features (skipped when the tensor has no sites, as in spconv)."""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn
from torch.fx.experimental.symbolic_shapes import guard_or_true

from sgn.compat.spconv.pytorch.core import SparseConvTensor
from sgn.sparse import batch_norm


class SparseModule(nn.Module):
    """Marks a module that takes a ``SparseConvTensor`` (``SparseSequential`` passes it the tensor)."""

    def __init__(self, name=None):
        super().__init__()
        self.name = name
        self._sparse_unique_name = ""


class _FeatureWise:
    """A torch module that, given a ``SparseConvTensor``, applies itself to the features."""

    def forward(self, input):
        if isinstance(input, SparseConvTensor):
            return input.replace_feature(super().forward(input.features))
        return super().forward(input)


class SparseBatchNorm(_FeatureWise, nn.BatchNorm1d):
    pass


class SparseSyncBatchNorm(_FeatureWise, nn.SyncBatchNorm):
    pass


class SparseReLU(_FeatureWise, nn.ReLU):
    pass


class SparseIdentity(_FeatureWise, nn.Identity):
    pass


def is_spconv_module(module: nn.Module) -> bool:
    return isinstance(module, (SparseModule, SparseBatchNorm, SparseReLU))


def is_sparse_conv(module: nn.Module) -> bool:
    """Whether ``module`` is one of the conv layers (``SparseConvolution`` marks itself)."""
    return getattr(module, "is_sparse_convolution", False)


class SparseSequential(SparseModule):
    """spconv's ``SparseSequential(*modules)``, ``SparseSequential(OrderedDict)`` or with keyword
    names; ``add(module, name=None)``."""

    def __init__(self, *args, **kwargs):
        super().__init__()
        if len(args) == 1 and isinstance(args[0], OrderedDict):
            for key, module in args[0].items():
                self.add_module(key, module)
        else:
            for idx, module in enumerate(args):
                self.add_module(str(idx), module)
        for name, module in kwargs.items():
            if name in self._modules:
                raise ValueError("name exists.")
            self.add_module(name, module)

    def __getitem__(self, idx: int) -> nn.Module:
        if not (-len(self) <= idx < len(self)):
            raise IndexError(f"index {idx} is out of range")
        return list(self._modules.values())[idx]

    def __len__(self) -> int:
        return len(self._modules)

    def add(self, module: nn.Module, name=None) -> None:
        if name is None:
            name = str(len(self._modules))
            if name in self._modules:
                raise KeyError("name exists")
        self.add_module(name, module)

    def forward(self, input):
        modules = list(self._modules.values())
        skip = False
        for i, module in enumerate(modules):
            if skip:  # a ReLU the BatchNorm before it took over
                skip = False
            elif is_spconv_module(module):
                input = module(input)
            elif isinstance(input, SparseConvTensor):
                # traced (torch.export / compile) with an unknown count: the layer runs, which on
                # no rows gives what skipping it gives in eval (no rows)
                if guard_or_true(input.indices.shape[0] != 0):
                    features, skip = batch_norm.feature_layer(modules, i, input.features)
                    input = input.replace_feature(features)
            else:
                input = module(input)
        return input


def assign_name_for_sparse_modules(module: nn.Module) -> None:
    for k, n in module.named_modules():
        if isinstance(n, SparseModule):
            n._sparse_unique_name = k


class Identity(nn.Module):
    def forward(self, input):
        return input

    def input_spatial_size(self, out_size):
        return out_size


class ToDense(SparseModule):
    """``SparseConvTensor`` -> channels-first dense tensor."""

    def forward(self, x: SparseConvTensor) -> torch.Tensor:
        return x.dense()


class RemoveGrid(SparseModule):
    def forward(self, x: SparseConvTensor) -> SparseConvTensor:
        x.grid = None
        return x
