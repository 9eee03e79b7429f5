"""``MinkowskiEngine.modules.resnet_block``: ``BasicBlock`` (two 3-wide convs) and ``Bottleneck``
(1, 3, 1; ``expansion = 4``), each with batch norms, ReLU and an optional ``downsample`` on the
residual, under ME's parameter names (``conv1``, ``norm1``, ..., ``downsample``), so ME checkpoints
load."""

from __future__ import annotations

import torch.nn as nn

from sgn.compat.MinkowskiEngine.convolution import MinkowskiConvolution
from sgn.compat.MinkowskiEngine.errors import require
from sgn.compat.MinkowskiEngine.nonlinearity import MinkowskiReLU
from sgn.compat.MinkowskiEngine.normalization import MinkowskiBatchNorm


class BasicBlock(nn.Module):
    """``relu(norm2(conv2(relu(norm1(conv1(x))))) + residual)``; ``conv1`` carries the stride."""

    expansion = 1

    def __init__(self, inplanes, planes, stride=1, dilation=1, downsample=None, bn_momentum=0.1, dimension=-1):
        super().__init__()
        require(dimension > 0, f"dimension must be positive, got {dimension}")
        self.conv1 = MinkowskiConvolution(inplanes, planes, kernel_size=3, stride=stride, dilation=dilation,
                                          dimension=dimension)
        self.norm1 = MinkowskiBatchNorm(planes, momentum=bn_momentum)
        self.conv2 = MinkowskiConvolution(planes, planes, kernel_size=3, stride=1, dilation=dilation,
                                          dimension=dimension)
        self.norm2 = MinkowskiBatchNorm(planes, momentum=bn_momentum)
        self.relu = MinkowskiReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        out = self.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        out += x if self.downsample is None else self.downsample(x)
        return self.relu(out)


class Bottleneck(nn.Module):
    """1-wide reduce, 3-wide (strided) conv, 1-wide expand to ``planes * 4``, each normed."""

    expansion = 4

    def __init__(self, inplanes, planes, stride=1, dilation=1, downsample=None, bn_momentum=0.1, dimension=-1):
        super().__init__()
        require(dimension > 0, f"dimension must be positive, got {dimension}")
        self.conv1 = MinkowskiConvolution(inplanes, planes, kernel_size=1, dimension=dimension)
        self.norm1 = MinkowskiBatchNorm(planes, momentum=bn_momentum)
        self.conv2 = MinkowskiConvolution(planes, planes, kernel_size=3, stride=stride, dilation=dilation,
                                          dimension=dimension)
        self.norm2 = MinkowskiBatchNorm(planes, momentum=bn_momentum)
        self.conv3 = MinkowskiConvolution(planes, planes * self.expansion, kernel_size=1, dimension=dimension)
        self.norm3 = MinkowskiBatchNorm(planes * self.expansion, momentum=bn_momentum)
        self.relu = MinkowskiReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        out = self.relu(self.norm1(self.conv1(x)))
        out = self.relu(self.norm2(self.conv2(out)))
        out = self.norm3(self.conv3(out))
        out += x if self.downsample is None else self.downsample(x)
        return self.relu(out)
