"""ME's element-wise layers (``MinkowskiNonlinearity``): each wraps the torch module of the same
name as ``self.module`` over the features (so ``inplace=True`` modifies them in place, as in ME),
and ``MinkowskiSinusoidal``."""

from __future__ import annotations

import torch
import torch.nn as nn

from sgn.compat.MinkowskiEngine.common import MinkowskiModuleBase


class MinkowskiNonlinearityBase(MinkowskiModuleBase):
    MODULE = None

    def __init__(self, *args, **kwargs):
        super().__init__()
        self.module = self.MODULE(*args, **kwargs)

    def forward(self, input):
        """input ``[N, C]`` (a SparseTensor or a TensorField) -> the same type and coordinates."""
        return input._with_features(self.module(input.F))

    def __repr__(self) -> str:
        return type(self).__name__ + "()"


def _layer(name: str, module: type) -> type:
    return type(name, (MinkowskiNonlinearityBase,), {"MODULE": module, "__module__": __name__,
                                                      "__doc__": f"``torch.nn.{module.__name__}`` over the features."})


MinkowskiELU = _layer("MinkowskiELU", nn.ELU)
MinkowskiHardshrink = _layer("MinkowskiHardshrink", nn.Hardshrink)
MinkowskiHardsigmoid = _layer("MinkowskiHardsigmoid", nn.Hardsigmoid)
MinkowskiHardtanh = _layer("MinkowskiHardtanh", nn.Hardtanh)
MinkowskiHardswish = _layer("MinkowskiHardswish", nn.Hardswish)
MinkowskiLeakyReLU = _layer("MinkowskiLeakyReLU", nn.LeakyReLU)
MinkowskiLogSigmoid = _layer("MinkowskiLogSigmoid", nn.LogSigmoid)
MinkowskiPReLU = _layer("MinkowskiPReLU", nn.PReLU)
MinkowskiReLU = _layer("MinkowskiReLU", nn.ReLU)
MinkowskiReLU6 = _layer("MinkowskiReLU6", nn.ReLU6)
MinkowskiRReLU = _layer("MinkowskiRReLU", nn.RReLU)
MinkowskiSELU = _layer("MinkowskiSELU", nn.SELU)
MinkowskiCELU = _layer("MinkowskiCELU", nn.CELU)
MinkowskiGELU = _layer("MinkowskiGELU", nn.GELU)
MinkowskiSigmoid = _layer("MinkowskiSigmoid", nn.Sigmoid)
MinkowskiSiLU = _layer("MinkowskiSiLU", nn.SiLU)
MinkowskiSoftplus = _layer("MinkowskiSoftplus", nn.Softplus)
MinkowskiSoftshrink = _layer("MinkowskiSoftshrink", nn.Softshrink)
MinkowskiSoftsign = _layer("MinkowskiSoftsign", nn.Softsign)
MinkowskiTanh = _layer("MinkowskiTanh", nn.Tanh)
MinkowskiTanhshrink = _layer("MinkowskiTanhshrink", nn.Tanhshrink)
MinkowskiThreshold = _layer("MinkowskiThreshold", nn.Threshold)
MinkowskiSoftmin = _layer("MinkowskiSoftmin", nn.Softmin)
MinkowskiSoftmax = _layer("MinkowskiSoftmax", nn.Softmax)
MinkowskiLogSoftmax = _layer("MinkowskiLogSoftmax", nn.LogSoftmax)
MinkowskiAdaptiveLogSoftmaxWithLoss = _layer("MinkowskiAdaptiveLogSoftmaxWithLoss", nn.AdaptiveLogSoftmaxWithLoss)
MinkowskiDropout = _layer("MinkowskiDropout", nn.Dropout)
MinkowskiAlphaDropout = _layer("MinkowskiAlphaDropout", nn.AlphaDropout)


class MinkowskiSinusoidal(MinkowskiModuleBase):
    """``MinkowskiSinusoidal(in_channel, out_channel)``: ``sin(F @ kernel + bias) * coef`` (``kernel
    [in, out]``, ``bias`` and ``coef`` ``[1, out]``, uniform in [0, 1) at construction)."""

    def __init__(self, in_channel, out_channel):
        super().__init__()
        self.in_channel = in_channel
        self.out_channel = out_channel
        self.kernel = nn.Parameter(torch.rand(in_channel, out_channel))
        self.bias = nn.Parameter(torch.rand(1, out_channel))
        self.coef = nn.Parameter(torch.rand(1, out_channel))

    def forward(self, input):
        return input._with_features(torch.sin(input.F.mm(self.kernel) + self.bias) * self.coef)
