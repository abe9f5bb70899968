"""The multi-task loss of the paper (eq. 4-6), with a periodic angle term beyond it.

Per ground truth, one responsible predictor: the cell holding its centre and the rotated anchor of
highest centred rotated IoU (so matching is already periodic in angle). Beyond the paper,
``positive_iou`` also makes every other anchor of that cell with centred IoU >= it responsible: more
positives per object, so a from-scratch run learns sooner (cpu preset, 1,200 rendered images, 416:
val mAP@0.5 0.12 vs 0.02 after 4 epochs; 0.33 after 8 epochs, which single-anchor assignment
reached only after 11). With a cell margin m > 0 (:mod:`detector.model`), the cells beside the centre
cell that lie nearer than m cells to the centre, across the border the centre is near, are responsible
as well, with the same anchors: YOLOv5's three cells per label. Terms, summed and divided by the batch size:

* centre: binary cross-entropy between sigmoid(tx), sigmoid(ty) and the centre's offset in its cell,
  mapped to [0, 1] as the decoding's cell margin m does, (offset + m) / (1 + 2m);
* size: squared error on sqrt(w), sqrt(h), both in grid cells (so their scale matches the offsets');
* angle: ``paper`` -- binary cross-entropy between atan(ta)/pi + 1/2 and the label's offset from the
  anchor mapped the same way, (angle - angle_a)/180 + 1/2; ``periodic`` -- see below;
* confidence: binary cross-entropy, target 1 for responsible predictors (with ``anchor_fit``, the
  anchor's centred IoU with the label over that of the label's best anchor: 1 for the best, less for the
  others that ``positive_iou`` adds, as YOLOv8's task-aligned targets are normalised per label; with
  ``iou_objectness``, the rotated IoU of the box each predicts with its label, as YOLOv5 does, so that the
  confidence ranks boxes by how well they fit) and 0 for the rest, except
  predictors whose decoded box already overlaps a label (rotated IoU > ``ignore_iou``), which are not
  pushed either way (YOLOv3);
* classes: binary cross-entropy per class (one-hot target).

A label flagged ignore (a last column of 1 in the labels, :mod:`synthgen.dataset.coco`) is neither
positive nor negative: it gets no responsible predictor and no box, class or objectness target, and
the predictors it would have been assigned to, like those whose decoded box overlaps it, are left out
of the no-object term too.

Eq. 7 of the paper, as printed, is not a valid cross-entropy. Every target here (an offset in [0, 1),
an objectness or class indicator) is a Bernoulli parameter t predicted through a sigmoid p, whose
cross-entropy is the binary one, -[t log p + (1 - t) log(1 - p)]; that is what is implemented.

Why ``periodic`` (the default): a rotated box has several parameterisations -- (w, h, a) is
(h, w, a + 90), a square is itself turned by 90 deg, a circle by any angle -- and the label's
normalised one (w >= h, a in [-90, 90)) jumps where h overtakes w or a crosses +-90. Matching by
rotated IoU and wrapping the offset into [-90, 90) (done in both modes, else the paper's BCE target
would leave [0, 1]) keep the responsible anchor near the box, but the paper's term still (1) treats
offsets of +89 and -89 deg as 178 deg apart, (2) penalises a square's equivalent quarter turn, and
(3) asks for an arbitrary labelled angle on circles. Periodic mode (1) takes, of the two
parameterisations, the one whose angle is nearest the anchor's (targets follow the box, not its
label); (2) penalises the angle error d by sin^2(k/2 * d) / (k/2)^2 -- equal to d^2 near 0, smooth and
periodic: k = 2 (period 180 deg) for rectangles and ellipses, k = 4 (90 deg) for squares; (3) drops
the angle term for circles. Which shapes are squares and circles is decided by
:func:`synthgen.geometry.angle_period` (sides within 5 %), the same rule evaluation uses.
Measured (cpu preset fitting 48 rendered close-ups, 150 steps, same seed): angle error 3.7 deg
periodic vs 7.4 deg paper, mAP@0.5:0.95 0.60 vs 0.56.

``box_loss="probiou"`` (the default, as in ``synthgen train``; ``"terms"`` is the paper's) replaces the centre,
size and angle terms with one: ``PROBIOU_WEIGHT * (1 - ProbIoU)``
of each responsible predictor's decoded box and its label (:func:`synthgen.geometry.probiou_pairwise`,
YOLOv8-OBB's box loss). It compares the two boxes' Gaussians, so it weighs centre, size and angle errors
by how much they move the box, and it needs no periodic case: a box's Gaussian is the same turned by
180 deg, a square's turned by 90 deg and a circle's at any angle (``mode`` then only picks which of a
label's parameterisations the targets hold, which ProbIoU does not see). The weight (5) was set once so that the
term starts at the order of the confidence terms; it was not tuned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from detector.model import BOX_FIELDS, CLASS_NAMES, MAX_LOG_SCALE, OUTPUT_STRIDE, decode, decode_boxes
from synthgen.geometry import (angle_diff_deg, angle_period, ellipse_iou_pairwise, overlapped_above, probiou_pairwise,
                               rbox_iou_matrix, rbox_iou_pairwise)

ANGLE_LOSSES = ("paper", "periodic")
BOX_LOSSES = ("terms", "probiou")
PROBIOU_WEIGHT = 5.0  # the box term's lambda under ``probiou`` (module docstring)


@dataclass(frozen=True)
class LossWeights:
    """The lambdas of eq. 4 (all 1 by default: every term is already on a comparable scale)."""

    centre: float = 1.0
    size: float = 1.0
    angle: float = 1.0
    obj: float = 1.0
    noobj: float = 1.0
    cls: float = 1.0


@dataclass(frozen=True)
class Targets:
    """Responsible predictors and what they should output (all 1-D over the matched labels)."""

    b: torch.Tensor
    gy: torch.Tensor
    gx: torch.Tensor
    a: torch.Tensor
    cls: torch.Tensor
    offset_xy: torch.Tensor  # (M, 2) centre offsets from the cell's corner, in cells: [-m, 1 + m)
    wh_cells: torch.Tensor  # (M, 2) target w, h in grid cells (parameterisation chosen for the anchor)
    dangle_deg: torch.Tensor  # (M,) target angle offset from the anchor, [-90, 90)
    angle_k: torch.Tensor  # (M,) 2 (period 180), 4 (period 90) or 0 (no angle: circle)
    anchor_fit: torch.Tensor  # (M,) the anchor's centred IoU with the label over the label's best anchor's


def build_targets(labels: torch.Tensor, anchors: torch.Tensor, grid: tuple[int, int], mode: str,
                  positive_iou: float | None = None, cell_margin: float = 0.0) -> Targets:
    """Assign labels ``(N, 7) [batch, cls, cx, cy, w, h, angle_deg]`` (input px) to predictors.

    Each label's responsible predictor is its cell's anchor of highest centred rotated IoU; with
    ``positive_iou``, every other anchor of that cell whose IoU reaches it is made responsible too; with
    ``cell_margin`` m > 0, the same anchors of the horizontal and the vertical neighbour cell nearer than
    m to the centre (module docstring).
    """
    if mode not in ANGLE_LOSSES:
        raise ValueError(f"angle loss must be one of {ANGLE_LOSSES}, got {mode!r}")
    lab = labels.detach().double().cpu().numpy()
    anc = anchors.detach().double().cpu().numpy()
    gh, gw = grid
    zeros_l, zeros_a = np.zeros((len(lab), 2)), np.zeros((len(anc), 2))
    iou = rbox_iou_matrix(torch.from_numpy(np.hstack([zeros_l, lab[:, 4:7]])),
                          torch.from_numpy(np.hstack([zeros_a, anc]))).numpy() if len(lab) else np.zeros((0, len(anc)))
    chosen = np.zeros(iou.shape, dtype=bool)
    chosen[np.arange(len(lab)), iou.argmax(axis=1) if len(lab) else []] = True
    if positive_iou is not None:
        chosen |= iou >= positive_iou
    rows, a = np.nonzero(chosen)
    fit = iou[rows, a] / np.maximum(iou.max(axis=1)[rows], 1e-12) if len(rows) else np.zeros(0)
    lab = lab[rows]
    cx, cy = lab[:, 2] / OUTPUT_STRIDE, lab[:, 3] / OUTPUT_STRIDE
    gx, gy = np.clip(np.floor(cx), 0, gw - 1), np.clip(np.floor(cy), 0, gh - 1)
    if cell_margin > 0:
        fx, fy = cx - gx, cy - gy
        step_x = np.where(fx < cell_margin, -1, np.where(fx > 1 - cell_margin, 1, 0))
        step_y = np.where(fy < cell_margin, -1, np.where(fy > 1 - cell_margin, 1, 0))
        beside_x = (step_x != 0) & (gx + step_x >= 0) & (gx + step_x < gw)
        beside_y = (step_y != 0) & (gy + step_y >= 0) & (gy + step_y < gh)
        keep = np.concatenate([np.ones(len(lab), bool), beside_x, beside_y])
        lab, a, fit = (np.concatenate([x] * 3)[keep] for x in (lab, a, fit))
        cx, cy = np.concatenate([cx] * 3)[keep], np.concatenate([cy] * 3)[keep]
        gx = np.concatenate([gx, gx + step_x, gx])[keep]
        gy = np.concatenate([gy, gy, gy + step_y])[keep]
    w, h, angle = lab[:, 4], lab[:, 5], lab[:, 6]
    d0 = angle_diff_deg(angle, anc[a, 2])
    if mode == "periodic":
        d1 = angle_diff_deg(angle + 90.0, anc[a, 2])
        swap = np.abs(d1) < np.abs(d0)
        tw, th, dangle = np.where(swap, h, w), np.where(swap, w, h), np.where(swap, d1, d0)
        period = np.array([angle_period(CLASS_NAMES[int(c)], wi, hi) for c, wi, hi in zip(lab[:, 1], w, h)])
        k = np.divide(360.0, period, out=np.zeros_like(period), where=period > 0)
    else:
        tw, th, dangle, k = w, h, d0, np.full(len(lab), 2)
    t = lambda x, dtype=torch.float32: torch.as_tensor(np.asarray(x), dtype=dtype)  # noqa: E731
    return Targets(
        b=t(lab[:, 0], torch.long), gy=t(gy, torch.long), gx=t(gx, torch.long), a=t(a, torch.long),
        cls=t(lab[:, 1], torch.long),
        offset_xy=t(np.stack([cx - gx, cy - gy], axis=1)).clamp(-cell_margin, 1 + cell_margin),
        wh_cells=t(np.stack([tw, th], axis=1) / OUTPUT_STRIDE),
        dangle_deg=t(dangle), angle_k=t(k), anchor_fit=t(fit))


def angle_term(pred_offset_rad: torch.Tensor, targets: Targets, mode: str) -> torch.Tensor:
    """Per-label angle loss; ``pred_offset_rad = atan(ta)``, in (-pi/2, pi/2)."""
    target_rad = torch.deg2rad(targets.dangle_deg.to(pred_offset_rad))
    if mode == "paper":
        p = (pred_offset_rad / math.pi + 0.5).clamp(1e-6, 1 - 1e-6)
        return F.binary_cross_entropy(p, target_rad / math.pi + 0.5, reduction="none")
    k = targets.angle_k.to(pred_offset_rad)
    half = (k / 2).clamp(min=1)
    return torch.where(k > 0, torch.sin(half * (pred_offset_rad - target_rad)) ** 2 / half ** 2,
                       torch.zeros_like(pred_offset_rad))


def ignore_mask(raw: torch.Tensor, anchors: torch.Tensor, labels: torch.Tensor, ignore_iou: float,
                cell_margin: float) -> torch.Tensor:
    """(B, H, W, A) True where a decoded prediction overlaps some label of its image above ``ignore_iou``."""
    with torch.no_grad():
        rboxes, _, _ = decode(raw.detach().float(), anchors, cell_margin=cell_margin)
        per_image = rboxes.shape[1:-1].numel()
        own = labels[:, 0].long()[:, None] * per_image + torch.arange(per_image, device=raw.device)  # (N, P)
        pairs = own.reshape(-1), torch.arange(len(labels), device=raw.device).repeat_interleave(per_image)
        over = overlapped_above(rboxes.reshape(-1, 5).double(), labels[:, 2:7].double(), ignore_iou, pairs=pairs)
    return over.view(rboxes.shape[:-1])


def responsible_boxes(p: torch.Tensor, anc: torch.Tensor, targets: Targets, cell_margin: float
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """(M, 5) boxes the responsible predictors decode (raw ``p``, their anchors ``anc``; with gradient) and
    (M, 5) their labels, in input px/deg."""
    cells = torch.stack([targets.gx, targets.gy], dim=1).to(p)
    pred = decode_boxes(p[:, :5], cells, anc, cell_margin)
    label = torch.cat([(targets.offset_xy.to(p) + cells) * OUTPUT_STRIDE, targets.wh_cells.to(p) * OUTPUT_STRIDE,
                       (anc[:, 2] + targets.dangle_deg.to(p))[:, None]], dim=1)
    return pred, label


def predicted_iou(p: torch.Tensor, anc: torch.Tensor, targets: Targets, cell_margin: float) -> torch.Tensor:
    """(M,) rotated IoU, without gradient, of the box each responsible predictor decodes (raw ``p``, its
    anchors ``anc``) with its label: the ellipse IoU for ellipses, the rectangle IoU for rectangles."""
    with torch.no_grad():
        pred, label = (b.double() for b in responsible_boxes(p, anc, targets, cell_margin))
        iou = torch.zeros(len(p), dtype=torch.float64, device=p.device)
        ellipse = targets.cls == CLASS_NAMES.index("ellipse")
        if ellipse.any():
            iou[ellipse] = ellipse_iou_pairwise(pred[ellipse], label[ellipse])
        if (~ellipse).any():
            iou[~ellipse] = rbox_iou_pairwise(pred[~ellipse], label[~ellipse])
        return iou.clamp(0, 1).to(p.dtype)


def detection_loss(raw: torch.Tensor, labels: torch.Tensor, anchors: torch.Tensor, mode: str = "periodic",
                   weights: LossWeights = LossWeights(), ignore_iou: float = 0.5,
                   positive_iou: float | None = None, cell_margin: float = 0.0,
                   iou_objectness: bool = False, box_loss: str = "probiou", anchor_fit: bool = False
                   ) -> tuple[torch.Tensor, dict]:
    """Total loss (scalar) and its terms, for raw head output (B, H, W, A, 6 + C) and labels (N, 7)
    ``[batch, cls, cx, cy, w, h, angle_deg]``, or (N, 8) with an ignore flag last (module docstring).
    ``cell_margin`` must be the model's (:class:`detector.model.ModelConfig`); ``iou_objectness`` wins
    over ``anchor_fit``."""
    raw = raw.float()
    batch, gh, gw, _, _ = raw.shape
    flagged = labels[:, 7] > 0 if labels.shape[1] > 7 else torch.zeros(len(labels), dtype=torch.bool,
                                                                        device=labels.device)
    labels = labels[:, :7]
    tg = build_targets(labels[~flagged], anchors, (gh, gw), mode, positive_iou, cell_margin)
    tg = Targets(**{k: v.to(raw.device) for k, v in tg.__dict__.items()})
    p = raw[tg.b, tg.gy, tg.gx, tg.a]  # (M, 6 + C)
    anc = anchors.to(raw)[tg.a]
    obj_target = torch.zeros(raw.shape[:-1], device=raw.device)
    positive = torch.zeros(raw.shape[:-1], dtype=torch.bool, device=raw.device)
    noobj = (~ignore_mask(raw, anchors, labels, ignore_iou, cell_margin) if len(labels)
             else torch.ones_like(obj_target, dtype=torch.bool))
    obj_target[tg.b, tg.gy, tg.gx, tg.a] = (predicted_iou(p, anc, tg, cell_margin) if iou_objectness
                                            else tg.anchor_fit if anchor_fit else 1.0)
    positive[tg.b, tg.gy, tg.gx, tg.a] = True
    noobj[positive] = False
    if flagged.any():
        ignored = build_targets(labels[flagged], anchors, (gh, gw), mode, positive_iou, cell_margin)
        at = [i.to(raw.device) for i in (ignored.b, ignored.gy, ignored.gx, ignored.a)]
        noobj[tuple(at)] = False

    if box_loss == "probiou":
        pred, label = responsible_boxes(p, anc, tg, cell_margin)
        box = {"box": PROBIOU_WEIGHT * (1 - probiou_pairwise(pred, label)).sum()}
    else:
        centre = F.binary_cross_entropy_with_logits(p[:, 0:2], (tg.offset_xy + cell_margin) / (1 + 2 * cell_margin),
                                                    reduction="sum")
        wh_pred = anc[:, :2] / OUTPUT_STRIDE * torch.exp(p[:, 2:4].clamp(max=MAX_LOG_SCALE))
        size = ((wh_pred.sqrt() - tg.wh_cells.sqrt()) ** 2).sum()
        angle = angle_term(torch.atan(p[:, 4]), tg, mode).sum()
        box = {"centre": weights.centre * centre, "size": weights.size * size, "angle": weights.angle * angle}
    obj_logit = raw[..., 5]
    obj = F.binary_cross_entropy_with_logits(obj_logit[positive], obj_target[positive], reduction="sum")
    noobj_loss = F.binary_cross_entropy_with_logits(obj_logit[noobj], obj_target[noobj], reduction="sum")
    cls = F.binary_cross_entropy_with_logits(p[:, BOX_FIELDS:], F.one_hot(tg.cls, raw.shape[-1] - BOX_FIELDS).to(p),
                                             reduction="sum")
    terms = {**box, "obj": weights.obj * obj, "noobj": weights.noobj * noobj_loss, "cls": weights.cls * cls}
    terms = {k: v / batch for k, v in terms.items()}
    total = sum(terms.values())
    return total, {k: float(v.detach()) for k, v in terms.items()}
