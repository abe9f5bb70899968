"""Local inception on FM2: parallel 1x1, 3x3, 5x5 and 3x3-max-pool branches, summed element-wise -> I2.

The paper sums the branches (rather than concatenating them as GoogLeNet does), so every branch keeps
FM2's width. Reading: each convolution branch is one CBL of its kernel size; the pooling branch is a
stride-1 3x3 max pool followed by a 1x1 CBL (as in GoogLeNet, so that it too is learned).
"""

from __future__ import annotations

import torch
from torch import nn

from detector.layers import CBL


class LocalInception(nn.Module):
    """``forward(FM2) -> I2`` of the same shape: sum of four receptive fields."""

    def __init__(self, channels: int):
        super().__init__()
        self.branch1 = CBL(channels, channels, 1)
        self.branch3 = CBL(channels, channels, 3)
        self.branch5 = CBL(channels, channels, 5)
        self.branch_pool = nn.Sequential(nn.MaxPool2d(3, stride=1, padding=1), CBL(channels, channels, 1))

    def forward(self, fm2: torch.Tensor) -> torch.Tensor:
        return self.branch1(fm2) + self.branch3(fm2) + self.branch5(fm2) + self.branch_pool(fm2)
