"""YOLOv3's Darknet-53 backbone, returning Y1, Y2, Y3 at strides 8, 16 and 32.

Darknet-53 is a 3x3 stem (32 channels) and five stages; each stage is a stride-2 3x3 CBL that doubles
the channels (64, 128, 256, 512, 1024) followed by 1, 2, 8, 8 and 4 residual blocks. ``width`` scales
every channel count and ``depth`` replaces the block counts, so the ``cpu`` preset keeps the topology.
"""

from __future__ import annotations

import torch
from torch import nn

from detector.layers import CBL, Residual

DARKNET53_DEPTH = (1, 2, 8, 8, 4)
DARKNET53_CHANNELS = (64, 128, 256, 512, 1024)


def scaled(channels: int, width: float) -> int:
    """``channels * width`` rounded to a multiple of 8 (at least 8): the width multiplier's rule."""
    return max(8, int(round(channels * width / 8)) * 8)


class Darknet53(nn.Module):
    """Darknet-53 feature extractor; ``forward(x) -> (Y1, Y2, Y3)`` at strides 8, 16, 32."""

    def __init__(self, width: float = 1.0, depth: tuple[int, ...] = DARKNET53_DEPTH):
        super().__init__()
        if len(depth) != 5:
            raise ValueError(f"Darknet-53 has 5 stages, depth gives {len(depth)}")
        c_prev = scaled(32, width)
        self.stem = CBL(3, c_prev, 3)
        stages = []
        for c, n in zip(DARKNET53_CHANNELS, depth):
            c = scaled(c, width)
            stages.append(nn.Sequential(CBL(c_prev, c, 3, stride=2), *[Residual(c) for _ in range(n)]))
            c_prev = c
        self.stages = nn.ModuleList(stages)
        self.out_channels = tuple(scaled(c, width) for c in DARKNET53_CHANNELS[2:])

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        outs = []
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return outs[2], outs[3], outs[4]
