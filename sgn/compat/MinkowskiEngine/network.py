"""``MinkowskiNetwork``: ME's abstract base of sparse networks (an ``nn.Module`` with ``self.D``)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch.nn as nn


class MinkowskiNetwork(nn.Module, ABC):
    def __init__(self, D: int):
        super().__init__()
        self.D = D

    @abstractmethod
    def forward(self, x):
        pass
