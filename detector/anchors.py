"""Rotated anchors: k-means with the 1 - IoU distance over the training labels' (w, h), crossed with
a fixed set of orientations.

The distance is YOLOv2's: boxes are compared as if centred on each other and axis-aligned, so the
clustering sees shape and size only; orientation is supplied by the crossing. IoU comes from
:func:`synthgen.geometry.rbox_iou_matrix` on centred, unrotated boxes (exact for them). Centres move to
the median of their members, which a few huge or tiny labels cannot drag. The table is stored in each
checkpoint, so a model always decodes with the anchors it was trained with.
"""

from __future__ import annotations

import numpy as np
import torch

from synthgen.geometry import rbox_iou_matrix


def _centred(wh: np.ndarray) -> torch.Tensor:
    zeros = np.zeros((len(wh), 1))
    return torch.from_numpy(np.hstack([zeros, zeros, wh, zeros]))


def wh_iou(wh_a: np.ndarray, wh_b: np.ndarray) -> np.ndarray:
    """IoU of centred, axis-aligned boxes: (N, 2) x (K, 2) -> (N, K)."""
    return rbox_iou_matrix(_centred(wh_a), _centred(wh_b)).numpy()


def kmeans_sizes(wh: np.ndarray, k: int, rng: np.random.Generator, restarts: int = 3,
                 max_iter: int = 100) -> np.ndarray:
    """k cluster sizes (k, 2) of the label sizes ``wh`` (N, 2) under d = 1 - IoU, sorted by area.

    Each restart seeds k-means++-style (the next centre drawn with probability proportional to its
    distance to the chosen ones); the restart with the highest mean best-IoU wins.
    """
    wh = np.asarray(wh, dtype=np.float64)
    if len(np.unique(wh, axis=0)) < k:
        raise ValueError(f"need at least {k} distinct label sizes for {k} anchor sizes, got {len(np.unique(wh, axis=0))}")
    best, best_fit = None, -1.0
    for _ in range(restarts):
        centres = wh[[rng.integers(len(wh))]]
        while len(centres) < k:
            d = 1.0 - wh_iou(wh, centres).max(axis=1)
            centres = np.vstack([centres, wh[rng.choice(len(wh), p=d / d.sum())]])
        assign = None
        for _ in range(max_iter):
            new_assign = wh_iou(wh, centres).argmax(axis=1)
            if assign is not None and np.array_equal(new_assign, assign):
                break
            assign = new_assign
            centres = np.array([np.median(wh[assign == j], axis=0) if np.any(assign == j) else centres[j]
                                for j in range(k)])
        fit = wh_iou(wh, centres).max(axis=1).mean()
        if fit > best_fit:
            best, best_fit = centres, fit
    return best[np.argsort(best.prod(axis=1))]


def rotated_anchors(sizes: np.ndarray, angles_deg) -> np.ndarray:
    """Cross sizes (k, 2) with orientations (m,) -> (k * m, 3) rows ``(w, h, angle_deg)``, size-major."""
    return np.array([(w, h, a) for w, h in sizes for a in angles_deg], dtype=np.float64)


def fit_anchors(wh: np.ndarray, k: int, angles_deg, rng: np.random.Generator) -> np.ndarray:
    """The rotated anchor table for labels of size ``wh`` (N, 2), normalised so that w >= h."""
    wh = np.sort(np.asarray(wh, dtype=np.float64), axis=1)[:, ::-1]
    return rotated_anchors(kmeans_sizes(wh, k, rng), angles_deg)
