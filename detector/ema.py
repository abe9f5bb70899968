"""An exponential moving average of the trained weights: what validation scores and checkpoints keep.

In a short budget the rate is large until late, and the weights of any single step carry its noise;
their running average is the better detector (Polyak averaging; YOLOv5's ModelEMA). The decay after
``u`` updates is ``min(MAX_DECAY, (1 + u) / (10 + u))``, so the average spans about the latest tenth of
the steps so far: early on it follows the fast-changing weights, late it smooths the final ones. Batch-norm
statistics are averaged like the weights; integer buffers (batch counters) are copied.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

MAX_DECAY = 0.999  # at most the latest ~1,000 steps


class WeightAverage:
    """``model``'s running average (``.model``, a frozen copy in eval mode), updated after each step."""

    def __init__(self, model: nn.Module, updates: int = 0):
        self.model = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.updates = updates

    def decay(self) -> float:
        return min(MAX_DECAY, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Fold ``model``'s current weights into the average."""
        self.updates += 1
        d = self.decay()
        for mean, now in zip(self.model.state_dict().values(), model.state_dict().values()):
            if mean.dtype.is_floating_point:
                mean.mul_(d).add_(now.detach(), alpha=1 - d)
            else:
                mean.copy_(now)
