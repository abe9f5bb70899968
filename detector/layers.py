"""Building blocks shared by the backbone, the pyramid fusion and the head: CBL and the Darknet residual."""

from __future__ import annotations

import torch
from torch import nn


class CBL(nn.Sequential):
    """Convolution (no bias) + batch norm + leaky ReLU(0.1): Darknet's basic unit, 'same' padding."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, stride: int = 1, act: str = "leaky"):
        activation = nn.LeakyReLU(0.1, inplace=True) if act == "leaky" else nn.ReLU(inplace=True)
        super().__init__(nn.Conv2d(c_in, c_out, k, stride, k // 2, bias=False), nn.BatchNorm2d(c_out), activation)


class Residual(nn.Module):
    """Darknet residual block: x + CBL3x3(CBL1x1(x)), the 1x1 halving the channels."""

    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(CBL(c, max(c // 2, 1), 1), CBL(max(c // 2, 1), c, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class Reorg(nn.Module):
    """YOLOv2's reorg (space-to-depth): each s x s patch of pixels becomes s^2 times the channels."""

    def __init__(self, stride: int = 2):
        super().__init__()
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.pixel_unshuffle(x, self.stride)
