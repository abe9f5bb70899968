"""Intersection over union of single shapes (numpy): polygons, rotated rectangles, ellipses.

For many pairs at once (NMS, evaluation, anchor matching) use the torch functions of
:mod:`synthgen.geometry.iou_torch`; ``ellipse_iou`` is one pair of those in float64.
"""

from __future__ import annotations

import numpy as np

from synthgen.geometry.rbox import _signed_area, rbox_to_polygon


def _clip_by_half_plane(poly, a, b):
    """Sutherland-Hodgman step: the part of ``poly`` left of the directed line ``a -> b``."""
    if len(poly) == 0:
        return poly
    d = b - a
    side = d[0] * (poly[:, 1] - a[1]) - d[1] * (poly[:, 0] - a[0])
    nxt = np.roll(poly, -1, axis=0)
    side_nxt = np.roll(side, -1)
    keep = side >= 0
    cross = (side >= 0) != (side_nxt >= 0)
    t = np.divide(side, side - side_nxt, out=np.zeros_like(side), where=cross)
    hit = poly + t[:, None] * (nxt - poly)
    out = np.stack([poly, hit], axis=1)[np.stack([keep, cross], axis=1)]
    return out


def _clip_near(p, q):
    """``clip_polygon`` in coordinates about ``q``'s mean (small cancellation far from (0, 0))."""
    origin = q.mean(axis=0)
    p, q = p - origin, q - origin
    if _signed_area(q) < 0:
        q = q[::-1]
    inter = p
    for a, b in zip(q, np.roll(q, -1, axis=0)):
        inter = _clip_by_half_plane(inter, a, b)
    return inter, p, q, origin


def clip_polygon(p, q):
    """The part ``(K, 2)`` of a simple polygon ``p`` ``(N, 2)`` inside the convex polygon ``q`` (either
    orientation): ``p`` clipped by each edge of ``q`` in turn (Sutherland-Hodgman), exact up to rounding.
    Fewer than 3 points when they do not overlap."""
    inter, _, _, origin = _clip_near(np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64))
    return inter + origin


def polygon_iou(p, q):
    """IoU of two simple polygons ``(N, 2)``, ``(M, 2)``, either orientation; ``q`` must be convex
    (:func:`clip_polygon`)."""
    inter, p, q, _ = _clip_near(np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64))
    inter_area = abs(_signed_area(inter)) if len(inter) >= 3 else 0.0
    union = abs(_signed_area(p)) + abs(_signed_area(q)) - inter_area
    return inter_area / union if union > 0 else 0.0


def convex_overlap(p, q):
    """Whether two convex polygons ``(N, 2)``, ``(M, 2)`` (either orientation) overlap by a positive area:
    ``polygon_iou(p, q) > 0`` without clipping. By the separating axis theorem they do unless the
    projections of both on the normal of some edge of either are disjoint or merely touch."""
    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    origin = q.mean(axis=0)  # small cancellation far from (0, 0), as in polygon_iou
    p, q = p - origin, q - origin
    edges = np.vstack([np.roll(p, -1, axis=0) - p, np.roll(q, -1, axis=0) - q])
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    pp, qq = p @ normals.T, q @ normals.T
    return not bool(np.any((pp.max(axis=0) <= qq.min(axis=0)) | (qq.max(axis=0) <= pp.min(axis=0))))


def rbox_iou(a, b):
    """IoU of two rotated rectangles ``[cx, cy, w, h, angle_deg]`` (exact polygon clipping)."""
    return polygon_iou(rbox_to_polygon(a), rbox_to_polygon(b))


def ellipse_iou(a, b, n=128):
    """IoU of the two ellipses inscribed in rboxes ``a`` and ``b`` (exact arcs and crossings, float64).

    One pair of :func:`synthgen.geometry.iou_torch.ellipse_iou_pairwise`, whose module docstring
    gives the method and its accuracy.
    """
    import torch

    from synthgen.geometry.iou_torch import ellipse_iou_pairwise

    a_t = torch.as_tensor(np.asarray(a, dtype=np.float64)).reshape(1, 5)
    b_t = torch.as_tensor(np.asarray(b, dtype=np.float64)).reshape(1, 5)
    return float(ellipse_iou_pairwise(a_t, b_t, n=n)[0])
