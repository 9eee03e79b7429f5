"""``MinkowskiNetwork``: ME's abstract base of sparse networks (an ``nn.Module`` with ``self.D``)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch.nn as nn

from sgn.compat.MinkowskiEngine.errors import unsupported


class MinkowskiNetwork(nn.Module, ABC):
    def __init__(self, D: int):
        super().__init__()
        self.D = D

    @abstractmethod
    def forward(self, x):
        pass

    def init(self, x):
        """ME 0.4's coordinate initialisation (ME 0.5.4's still calls the 0.4 API and fails)."""
        raise unsupported("MinkowskiNetwork.init (the 0.4 API; coordinates are set up by SparseTensor)")
