"""Iterative feature pyramid fusion (IFPF): Y1, Y2, Y3 -> FM1, FM2, FM3, top-down.

Reading of the paper's passage ("nearest-neighbour upsampling of all preceding maps, concatenation with
the next, 1x1 convolutions to reduce channels before element-wise addition with the lateral map, a 3x3
convolution against aliasing; FM2 and FM3 reused twice"), taken literally, level by level from the
coarsest:

    FM3 = CBL3x3( lateral3(Y3) )
    FM2 = CBL3x3( reduce2(cat[up2(FM3), Y2])          + lateral2(Y2) )
    FM1 = CBL3x3( reduce1(cat[up4(FM3), up2(FM2), Y1]) + lateral1(Y1) )

"All preceding maps" are every coarser fused map already made (so FM3 enters FM2 and FM1 and FM2
enters FM1 -- each is used again in the next fusions, the "reuse"); "the next" is the backbone map of
the level being built; ``reduce`` and ``lateral`` are 1x1 CBLs to the common width ``channels``;
upsampling is nearest-neighbour.
"""

from __future__ import annotations

import torch
from torch import nn

from detector.layers import CBL


class IFPF(nn.Module):
    """``forward((Y1, Y2, Y3)) -> (FM1, FM2, FM3)``, each with ``channels`` channels at strides 8, 16, 32."""

    def __init__(self, in_channels: tuple[int, int, int], channels: int):
        super().__init__()
        c1, c2, c3 = in_channels
        self.lateral = nn.ModuleList([CBL(c, channels, 1) for c in (c1, c2, c3)])
        # reduce[i] sees the fused maps above level i (2 - i of them) plus Y_i.
        self.reduce = nn.ModuleList([CBL(2 * channels + c1, channels, 1), CBL(channels + c2, channels, 1)])
        self.smooth = nn.ModuleList([CBL(channels, channels, 3) for _ in range(3)])

    def forward(self, ys: tuple[torch.Tensor, torch.Tensor, torch.Tensor]):
        y1, y2, y3 = ys
        fm3 = self.smooth[2](self.lateral[2](y3))
        fm2 = self._fuse(1, [fm3], y2)
        fm1 = self._fuse(0, [fm3, fm2], y1)
        return fm1, fm2, fm3

    def _fuse(self, level: int, coarser: list[torch.Tensor], y: torch.Tensor) -> torch.Tensor:
        size = y.shape[-2:]
        ups = [nn.functional.interpolate(fm, size=size, mode="nearest") for fm in coarser]
        reduced = self.reduce[level](torch.cat(ups + [y], dim=1))
        return self.smooth[level](reduced + self.lateral[level](y))
