"""EfficientNet (Tan & Le 2019) with TensorFlow "same" padding, in timm's ``tf_efficientnet_*`` layout.

Written here so that no timm dependency is needed; parameter and buffer names equal timm's
(``conv_stem``, ``bn1``, ``blocks.<stage>.<block>.{conv_dw, bn1, se.conv_reduce, se.conv_expand,
conv_pw, bn2}`` for the first stage's depthwise-separable blocks, ``{conv_pw, bn1, conv_dw, bn2,
se.*, conv_pwl, bn3}`` for the inverted residuals, ``conv_head``, ``bn2``), so an ImageNet
checkpoint such as timm's ``tf_efficientnet_b7_ns`` loads from a local file. The classifier
is not built (its keys are ignored when loading): B7 (width 2.0, depth 3.1) has 63,786,960
parameters here, the published 66,347,960 less the 2560 x 1000 + 1000 classifier.

TF "same" padding: a stride-1 convolution pads ``(k - 1) / 2`` on every side (what TF does for
odd kernels), a stride-2 one pads ``max((ceil(n / s) - 1) s + k - n, 0)`` in total per axis, the
odd pixel at the bottom / right (as TF, and timm's ``Conv2dSame``). BatchNorm eps is TF's 1e-3.

Feature levels for the image encoder (``out_indices``, 1-based): level ``l`` has stride
``2^l``: 1 = stage 0 (stride 2), 2 = stage 1 (4), 3 = stage 2 (8), 4 = stage 4 (16),
5 = the 1x1 head conv after stage 6 (32; MonoScene's bottleneck, 2560 channels for B7).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

BN_EPS = 1e-3
# EfficientNet-B0 stages: (block type, repeats, kernel, stride, expansion, out channels); SE ratio 0.25
B0_STAGES: tuple[tuple[str, int, int, int, int, int], ...] = (
    ("ds", 1, 3, 1, 1, 16), ("ir", 2, 3, 2, 6, 24), ("ir", 2, 5, 2, 6, 40), ("ir", 3, 3, 2, 6, 80),
    ("ir", 3, 5, 1, 6, 112), ("ir", 4, 5, 2, 6, 192), ("ir", 1, 3, 1, 6, 320),
)
LEVEL_STAGE = {1: 0, 2: 1, 3: 2, 4: 4}  # feature level -> last stage of that stride (level 5: the head)
VARIANTS = {"b0": (1.0, 1.0), "b1": (1.0, 1.1), "b2": (1.1, 1.2), "b3": (1.2, 1.4), "b4": (1.4, 1.8),
            "b5": (1.6, 2.2), "b6": (1.8, 2.6), "b7": (2.0, 3.1)}


def round_channels(c: float, multiplier: float, divisor: int = 8) -> int:
    """Width scaling: ``c * multiplier`` to the nearest multiple of ``divisor`` (never below 90 %)."""
    v = c * multiplier
    new = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new + divisor if new < 0.9 * v else new


def round_repeats(r: int, multiplier: float) -> int:
    return int(math.ceil(r * multiplier))


class Conv2dSame(nn.Conv2d):
    """``nn.Conv2d`` with TF "same" padding (static for stride 1, input-dependent for stride 2)."""

    def __init__(self, cin: int, cout: int, k: int, stride: int = 1, groups: int = 1, bias: bool = False):
        super().__init__(cin, cout, k, stride, padding=(k - 1) // 2 if stride == 1 else 0, groups=groups, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride[0] == 1:
            return super().forward(x)
        pads = []
        for n, k, s in zip(x.shape[-2:], self.kernel_size, self.stride):
            total = max((math.ceil(n / s) - 1) * s + k - n, 0)
            pads.append((total // 2, total - total // 2))
        x = F.pad(x, (pads[1][0], pads[1][1], pads[0][0], pads[0][1]))
        return F.conv2d(x, self.weight, self.bias, self.stride, 0, self.dilation, self.groups)


class SqueezeExcite(nn.Module):
    """``x * sigmoid(conv_expand(SiLU(conv_reduce(mean_hw(x)))))``."""

    def __init__(self, channels: int, reduced: int):
        super().__init__()
        self.conv_reduce = nn.Conv2d(channels, reduced, 1)
        self.conv_expand = nn.Conv2d(reduced, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.conv_expand(F.silu(self.conv_reduce(x.mean((2, 3), keepdim=True))))
        return x * torch.sigmoid(s)


def _bn(c: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(c, eps=BN_EPS)


class DepthwiseSeparable(nn.Module):
    """Stage-0 block: depthwise k x k, BN, SiLU, SE, pointwise 1x1, BN (+ identity when shapes allow)."""

    def __init__(self, cin: int, cout: int, k: int, stride: int, se_ratio: float = 0.25):
        super().__init__()
        self.conv_dw = Conv2dSame(cin, cin, k, stride, groups=cin)
        self.bn1 = _bn(cin)
        self.se = SqueezeExcite(cin, max(1, round(cin * se_ratio)))
        self.conv_pw = nn.Conv2d(cin, cout, 1, bias=False)
        self.bn2 = _bn(cout)
        self.skip = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [N, cin, H, W] -> [N, cout, H / stride, W / stride]."""
        y = self.bn2(self.conv_pw(self.se(F.silu(self.bn1(self.conv_dw(x))))))
        return x + y if self.skip else y


class InvertedResidual(nn.Module):
    """MBConv: 1x1 expand, BN, SiLU, depthwise k x k, BN, SiLU, SE (on the block input's width / 4),
    1x1 project, BN (+ identity when shapes allow)."""

    def __init__(self, cin: int, cout: int, k: int, stride: int, expansion: int, se_ratio: float = 0.25):
        super().__init__()
        mid = cin * expansion
        self.conv_pw = nn.Conv2d(cin, mid, 1, bias=False)
        self.bn1 = _bn(mid)
        self.conv_dw = Conv2dSame(mid, mid, k, stride, groups=mid)
        self.bn2 = _bn(mid)
        self.se = SqueezeExcite(mid, max(1, round(mid * se_ratio / expansion)))
        self.conv_pwl = nn.Conv2d(mid, cout, 1, bias=False)
        self.bn3 = _bn(cout)
        self.skip = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [N, cin, H, W] -> [N, cout, H / stride, W / stride]."""
        y = F.silu(self.bn1(self.conv_pw(x)))
        y = self.se(F.silu(self.bn2(self.conv_dw(y))))
        y = self.bn3(self.conv_pwl(y))
        return x + y if self.skip else y


class EfficientNet(nn.Module):
    """EfficientNet feature extractor; ``forward`` returns the requested feature levels.

    Args:
        width_mult, depth_mult: compound scaling (B7: 2.0, 3.1; :data:`VARIANTS`).
        out_indices: feature levels 1..5 (stride ``2^level``) to return, fine to coarse.
    """

    def __init__(self, width_mult: float = 2.0, depth_mult: float = 3.1, out_indices: Sequence[int] = (3, 4, 5)):
        super().__init__()
        self.out_indices = tuple(int(i) for i in out_indices)
        if not self.out_indices or not all(1 <= i <= 5 for i in self.out_indices):
            raise ValueError(f"efficientnet out_indices must be feature levels in 1..5, got {list(out_indices)}")
        self.width_mult, self.depth_mult = float(width_mult), float(depth_mult)
        stem = round_channels(32, width_mult)
        self.conv_stem = Conv2dSame(3, stem, 3, 2)
        self.bn1 = _bn(stem)
        stages, cin, self.stage_out = [], stem, []
        for kind, r, k, s, e, c in B0_STAGES:
            cout = round_channels(c, width_mult)
            blocks = []
            for i in range(round_repeats(r, depth_mult)):
                stride = s if i == 0 else 1
                blocks.append(DepthwiseSeparable(cin, cout, k, stride) if kind == "ds"
                              else InvertedResidual(cin, cout, k, stride, e))
                cin = cout
            stages.append(nn.Sequential(*blocks))
            self.stage_out.append(cout)
        self.blocks = nn.Sequential(*stages)
        self.num_features = round_channels(1280, width_mult)
        self.conv_head = nn.Conv2d(cin, self.num_features, 1, bias=False)
        self.bn2 = _bn(self.num_features)
        self.level_channels = [self.stage_out[LEVEL_STAGE[lv]] for lv in (1, 2, 3, 4)] + [self.num_features]

    @property
    def stride(self) -> int:
        """Stride of the finest requested level."""
        return 2 ** min(self.out_indices)

    def channels(self) -> list[int]:
        """Channels of each requested level, in ``out_indices`` order."""
        return [self.level_channels[i - 1] for i in self.out_indices]

    def unused_modules(self) -> list[str]:
        """Stages (and the head) after the last requested level: built for checkpoint parity, never run."""
        last = max(self.out_indices)
        if last == 5:
            return []
        return [f"blocks.{s}" for s in range(LEVEL_STAGE[last] + 1, len(B0_STAGES))] + ["conv_head", "bn2"]

    def frozen_modules(self, frozen_stages: int) -> list[nn.Module]:
        """The stem and the stages of feature levels 1..``frozen_stages`` (``-1`` / 0: the stem only)."""
        mods: list[nn.Module] = [self.conv_stem, self.bn1]
        if frozen_stages >= 1:
            last = len(B0_STAGES) - 1 if frozen_stages >= 5 else LEVEL_STAGE[min(frozen_stages, 4)]
            mods += [self.blocks[s] for s in range(last + 1)]
            if frozen_stages >= 5:
                mods += [self.conv_head, self.bn2]
        return mods

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x [N, 3, H, W] -> per requested level ``l``: [N, C_l, ceil(H / 2^l), ceil(W / 2^l)]."""
        x = F.silu(self.bn1(self.conv_stem(x)))
        want = set(self.out_indices)
        level_of_stage = {s: lv for lv, s in LEVEL_STAGE.items()}
        outs: dict[int, torch.Tensor] = {}
        last_stage = len(B0_STAGES) - 1 if 5 in want else LEVEL_STAGE[max(want)]
        for s in range(last_stage + 1):
            x = self.blocks[s](x)
            if level_of_stage.get(s) in want:
                outs[level_of_stage[s]] = x
        if 5 in want:
            outs[5] = F.silu(self.bn2(self.conv_head(x)))
        return [outs[i] for i in self.out_indices]


def efficientnet(variant: str = "b7", out_indices: Sequence[int] = (3, 4, 5)) -> EfficientNet:
    """``tf_efficientnet_<variant>`` without its classifier."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown EfficientNet variant {variant!r}; expected one of {sorted(VARIANTS)}")
    return EfficientNet(*VARIANTS[variant], out_indices=out_indices)
