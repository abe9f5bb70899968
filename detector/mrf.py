"""Multi-receptive-field fusion (MRF) and the prediction head.

FM1 (stride 8), I2 (stride 16) and FM3 (stride 32) are brought to one size and concatenated (a route
layer). Reading of "reorg/route layers bring FM1, I2, FM3 to one size": the common size is I2's,
stride 16 -- FM1 through a reorg (space-to-depth, x4 channels), FM3 through nearest-neighbour
upsampling -- so a single 26x26 grid at 416x416 serves small and large objects alike. Then a residual
block, a CBL block (1x1, back to the neck width), a 3x3 convolution with BN + ReLU, and the final 1x1
convolution to the prediction tensor. That last 1x1 has a bias and no BN/activation: its outputs are
the raw t-values and logits the head decodes (a ReLU there would forbid negative offsets).

``fused_residual`` False swaps the first two: the 1x1 CBL brings the fused map to the neck width and the
residual block works there. On the cpu preset the residual on the 6x-wide fused map holds 55 % of the
network's weights and a fifth of a training step's time (256x192, batch 8, one thread), yet both presets
keep it: in the same 40 minutes the narrow head took 24 % more steps and scored lower on held-out data
(``bench/ABLATION.md``).

Prediction tensor: per cell and per rotated anchor ``(tx, ty, tw, th, ta, confidence, class scores)``.
"""

from __future__ import annotations

import torch
from torch import nn

from detector.layers import CBL, Reorg, Residual

OUTPUT_STRIDE = 16
BOX_FIELDS = 6  # tx, ty, tw, th, ta, confidence


class MRFHead(nn.Module):
    """``forward(FM1, I2, FM3) -> (B, H, W, A, 6 + num_classes)`` raw predictions at stride 16."""

    def __init__(self, channels: int, num_anchors: int, num_classes: int, fused_residual: bool = True):
        super().__init__()
        self.num_anchors, self.num_classes, self.fused_residual = num_anchors, num_classes, fused_residual
        self.reorg = Reorg(2)
        fused = 4 * channels + channels + channels
        self.residual = Residual(fused if fused_residual else channels)
        self.cbl = CBL(fused, channels, 1)
        self.conv3 = CBL(channels, channels, 3, act="relu")
        self.predict = nn.Conv2d(channels, num_anchors * (BOX_FIELDS + num_classes), 1)

    def forward(self, fm1: torch.Tensor, i2: torch.Tensor, fm3: torch.Tensor) -> torch.Tensor:
        up3 = nn.functional.interpolate(fm3, size=i2.shape[-2:], mode="nearest")
        x = torch.cat([self.reorg(fm1), i2, up3], dim=1)
        x = self.cbl(self.residual(x)) if self.fused_residual else self.residual(self.cbl(x))
        x = self.predict(self.conv3(x))
        b, _, h, w = x.shape
        return x.view(b, self.num_anchors, BOX_FIELDS + self.num_classes, h, w).permute(0, 3, 4, 1, 2)
