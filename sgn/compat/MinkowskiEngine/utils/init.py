"""``ME.utils.kaiming_normal_``: He-normal initialisation of a conv ``kernel`` with torch's fan of
that tensor (``fan_in`` / ``fan_out`` of ``[K, Cin, Cout]`` as torch computes them)."""

from __future__ import annotations

import math

import torch
from torch.nn.init import _calculate_fan_in_and_fan_out


def kaiming_normal_(tensor: torch.Tensor, a: float = 0, mode: str = "fan_in", nonlinearity: str = "leaky_relu"):
    mode = mode.lower()
    if mode not in ("fan_in", "fan_out"):
        raise ValueError(f"Mode {mode} not supported, please use one of ['fan_in', 'fan_out']")
    fan_in, fan_out = _calculate_fan_in_and_fan_out(tensor)
    std = torch.nn.init.calculate_gain(nonlinearity, a) / math.sqrt(fan_in if mode == "fan_in" else fan_out)
    with torch.no_grad():
        return tensor.normal_(0, std)
