"""The rotated ellipse/rectangle detector: Darknet-53 -> IFPF -> local inception on FM2 -> MRF head.

Presets share one topology and differ in width and depth:

* ``paper``: full Darknet-53 (width 1, blocks 1-2-8-8-4), 256-channel neck, 416x416 input.
* ``cpu``: width 1/8, blocks 1-1-2-2-1, 64-channel neck, 256 px: the same modules, small enough to train in
  about half an hour on two CPU cores and to run at video rate there. A CPU budget is steps
  (``bench/ABLATION.md``): in the same 20-minute budget on one core the detector took 900 steps at 416,
  1,457 at 320 and 2,498 at 256 and scored held-out mAP@0.5 0.115, 0.160 and 0.212.
  A 640x480 frame's smallest tops (20 px) are still 8 px at 256. The head keeps the paper's residual on
  the fused map: at the neck width (``fused_residual`` False, :mod:`detector.mrf`) a step is a fifth
  cheaper but learns less, and at the 40-minute default budget it scored 0.419 against 0.437.

Head decoding (per cell (cx, cy) and rotated anchor (pw, ph, angle_a)), in input pixels, with the
config's cell margin m::

    bx = ((1 + 2m) sigmoid(tx) - m + cx) * stride      bw = pw * exp(tw)
    by = ((1 + 2m) sigmoid(ty) - m + cy) * stride      bh = ph * exp(th)
    angle = angle_a + atan(ta)  (degrees; wrapped into [-90, 90) by geometry.normalize_rbox)

m = 0 is the paper's (a centre stays inside its cell); m = 0.5 is YOLOv5's, which lets the cells next
to a centre predict it too, so the loss can give each label three cells instead of one
(:mod:`detector.loss`).

The predicted (w, h) need not satisfy w >= h; decoded boxes are normalised before they leave the
detector, so every output follows the convention of :mod:`synthgen.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import torch
from torch import nn

from detector.darknet53 import DARKNET53_DEPTH, Darknet53
from detector.ifpf import IFPF
from detector.inception import LocalInception
from detector.mrf import BOX_FIELDS, OUTPUT_STRIDE, MRFHead

CLASS_NAMES = ("ellipse", "rectangle")  # class index i is COCO category_id i + 1
MAX_LOG_SCALE = 4.0  # tw, th clamp when decoding: exp(4) = 55x the anchor, beyond any label


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild the network (stored in every checkpoint)."""

    preset: str
    width: float
    depth: tuple[int, ...]
    neck: int
    img: int
    num_classes: int = len(CLASS_NAMES)
    num_sizes: int = 3  # k of the k-means anchor sizes
    angles: tuple[float, ...] = (-90.0, -60.0, -30.0, 0.0, 30.0, 60.0)  # anchor orientations, degrees
    cell_margin: float = 0.0  # how far (in cells) a predicted centre may leave its cell: 0 (paper) or 0.5
    fused_residual: bool = True  # the head's residual block on the fused map (paper) or at the neck width (mrf)

    @property
    def num_anchors(self) -> int:
        return self.num_sizes * len(self.angles)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "ModelConfig":
        return cls(**{**d, "depth": tuple(d["depth"]), "angles": tuple(d["angles"])})


PRESETS = {
    "paper": ModelConfig(preset="paper", width=1.0, depth=DARKNET53_DEPTH, neck=256, img=416),
    "cpu": ModelConfig(preset="cpu", width=0.125, depth=(1, 1, 2, 2, 1), neck=64, img=256),
}


def preset_config(name: str, img: int | None = None) -> ModelConfig:
    """The named preset, optionally at another input size (a multiple of 32)."""
    from synthgen.errors import UserError

    if name not in PRESETS:
        raise UserError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    config = PRESETS[name] if img is None else replace(PRESETS[name], img=img)
    if config.img % 32 or config.img < 64:
        raise UserError(f"--img {config.img} must be a multiple of 32 and at least 64 (the backbone's stride)")
    return config


class RotatedDetector(nn.Module):
    """``forward(images (B,3,S,S) in [0,1]) -> raw predictions (B, S/16, S/16, A, 6 + C)``."""

    def __init__(self, config: ModelConfig, anchors: torch.Tensor):
        super().__init__()
        if anchors.shape != (config.num_anchors, 3):
            raise ValueError(f"anchors must be ({config.num_anchors}, 3), got {tuple(anchors.shape)}")
        self.config = config
        self.backbone = Darknet53(config.width, config.depth)
        self.ifpf = IFPF(self.backbone.out_channels, config.neck)
        self.inception = LocalInception(config.neck)
        self.head = MRFHead(config.neck, config.num_anchors, config.num_classes, config.fused_residual)
        self.register_buffer("anchors", anchors.float().clone())  # (A, 3): pw, ph px; angle deg
        self._init_confidence_bias()
        # channels-last is oneDNN's fast layout on the CPU (and the tensor cores' on a GPU); interleaved
        # A/B runs of the cpu preset here: batch-8 training step 2.30 vs 2.66 s, batch-1 inference
        # 18 vs 13 img/s (1 thread, machine shared).
        self.to(memory_format=torch.channels_last)

    def _init_confidence_bias(self, prior: float = 0.01) -> None:
        """Start every confidence at ``prior``: with ~10^4 anchors and a handful of objects, a 0.5 start
        would make the first steps only about suppressing background (RetinaNet's prior trick)."""
        bias = self.head.predict.bias.detach().view(self.config.num_anchors, -1)
        bias[:, 5] = -math.log((1 - prior) / prior)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        fm1, fm2, fm3 = self.ifpf(self.backbone(images.contiguous(memory_format=torch.channels_last)))
        return self.head(fm1, self.inception(fm2), fm3)


def cell_offset(t: torch.Tensor, cell_margin: float) -> torch.Tensor:
    """A raw centre output -> the centre's offset from its cell's corner, in cells: (-m, 1 + m)."""
    return (1 + 2 * cell_margin) * torch.sigmoid(t) - cell_margin


def decode_boxes(t: torch.Tensor, cells: torch.Tensor, anchors: torch.Tensor, cell_margin: float) -> torch.Tensor:
    """Raw box fields ``t (..., 5)`` of predictors in grid ``cells (..., 2)`` (x, y) with ``anchors (..., 3)``
    -> rboxes ``(..., 5)`` in input px/deg (module docstring; all three broadcast)."""
    centre = (cell_offset(t[..., 0:2], cell_margin) + cells) * OUTPUT_STRIDE
    size = anchors[..., :2] * torch.exp(t[..., 2:4].clamp(max=MAX_LOG_SCALE))
    angle = anchors[..., 2] + torch.rad2deg(torch.atan(t[..., 4]))
    return torch.cat([centre, size, angle[..., None]], dim=-1)


def decode(raw: torch.Tensor, anchors: torch.Tensor, *, cell_margin: float
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw head output -> (rboxes (B,H,W,A,5) input px/deg, confidence (B,H,W,A), class probs (B,H,W,A,C)).

    Angles are ``angle_a + atan(ta)`` without wrapping; callers normalise before use as labels.
    ``cell_margin``: the model config's (module docstring).
    """
    b, h, w, a, _ = raw.shape
    ys, xs = torch.meshgrid(torch.arange(h, device=raw.device), torch.arange(w, device=raw.device), indexing="ij")
    cells = torch.stack([xs, ys], dim=-1)[None, :, :, None, :].to(raw.dtype)
    rboxes = decode_boxes(raw[..., :5], cells, anchors.to(raw.dtype), cell_margin)
    return rboxes, torch.sigmoid(raw[..., 5]), torch.sigmoid(raw[..., BOX_FIELDS:])
