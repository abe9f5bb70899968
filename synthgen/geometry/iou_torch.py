"""Vectorised IoU of rotated rectangles and ellipses, and rotated NMS (torch, any device).

Rectangles: by Green's theorem the overlap area is a sum over its boundary, which consists of
the parts of each rectangle's edges inside the other; each part is a Liang-Barsky clip in the
other rectangle's own frame, where it is axis-aligned. Exact up to rounding, with no sorting and
fixed-size arrays (see ``_rect_intersection_area`` for edges that lie on one line).

Ellipses: IoU is unchanged by an affine map, so map ellipse ``a`` onto the unit disk and ellipse
``b`` with it; ``b`` becomes an ellipse, taken as an ``n``-gon of exactly its area. The area of a
disk and a polygon is exact in closed form: the sum over polygon edges ``p -> q`` of the signed
area of triangle ``(0, p, q)`` within the disk (chord parts inside, circular sectors outside). Only
``b``'s boundary is approximated; the IoU error is below 1e-3 at ``n = 32`` and 1e-7 at ``n = 512``.

Work is done in the boxes' own frames, so float32 keeps its precision far from the image origin;
coordinates are kept as separate x and y arrays (torch reduces tiny trailing dimensions slowly).
Pairs whose axis-aligned bounding boxes miss each other are never sent to a kernel. These functions compute values for NMS, evaluation and anchor matching; they are not
meant for back-propagation.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import torch

_PAIR_CHUNK = 1 << 15  # pairs per kernel call: bounds memory at a few tens of MB


def _as_rboxes(x, name):
    x = torch.as_tensor(x)
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    if x.ndim != 2 or x.shape[1] != 5:
        raise ValueError(f"{name} must be rboxes of shape (N, 5), got {tuple(x.shape)}")
    return x


def _box_edges(cx, cy, cos, sin, half, box_half, scale, shared_sides=None):
    """Clip a rectangle's four edges to an axis-aligned box ``[-box_half, box_half]`` (Liang-Barsky).

    The rectangle (centre ``cx, cy``, axis direction ``cos, sin``, half sizes ``half``) is given in
    the box's frame, its edges in cv2.boxPoints order. Returns, summed over the clipped edges
    ``[x0, x1]``, ``cross(x0, x1) / 2`` and ``x1 - x0``, and which edges lie on which box side
    ``(P, 4 edges, 4 sides: x = +hx, y = +hy, x = -hx, y = -hy)``.

    An edge lying on a box side (within rounding) is kept, unclipped by that side, when the two run
    the same way, and dropped when they run opposite ways -- unless ``shared_sides`` is given: then
    those edges are dropped and no other edge is decided by side (see ``_rect_intersection_area``).
    """
    eps = torch.finfo(cx.dtype).eps
    sx = cx.new_tensor([-1.0, -1.0, 1.0, 1.0])
    sy = cx.new_tensor([1.0, -1.0, -1.0, 1.0])
    hu, hv = half[:, 0:1], half[:, 1:2]
    px = cx[:, None] + hu * cos[:, None] * sx - hv * sin[:, None] * sy
    py = cy[:, None] + hu * sin[:, None] * sx + hv * cos[:, None] * sy
    dx, dy = px.roll(-1, 1) - px, py.roll(-1, 1) - py
    tau = (64 * eps) * torch.hypot(dx, dy)
    delta = (64 * eps) * scale[:, None]

    def slab(p, d, h):
        parallel = d.abs() <= tau
        inv = 1 / torch.where(parallel, torch.ones_like(d), d)
        ta, tb = (h - p) * inv, (-h - p) * inv
        enter = torch.where(parallel, torch.full_like(d, -math.inf), torch.minimum(ta, tb))
        leave = torch.where(parallel, torch.full_like(d, math.inf), torch.maximum(ta, tb))
        on_pos, on_neg = parallel & ((h - p).abs() <= delta), parallel & ((h + p).abs() <= delta)
        return parallel & ((p.abs() - h) > 0), enter, leave, on_pos, on_neg

    out_x, enter_x, leave_x, on_0, on_2 = slab(px, dx, box_half[:, 0:1])
    out_y, enter_y, leave_y, on_1, on_3 = slab(py, dy, box_half[:, 1:2])
    on_side = torch.stack([on_0, on_1, on_2, on_3], -1)
    if shared_sides is None:  # sides are traversed +y, -x, -y, +x
        on_x, on_y = on_0 | on_2, on_1 | on_3
        opposite = (on_0 & (dy < 0)) | (on_2 & (dy > 0)) | (on_1 & (dx > 0)) | (on_3 & (dx < 0))
        outside = (out_x & ~on_x) | (out_y & ~on_y) | opposite
    else:
        outside = out_x | out_y | shared_sides
    t0 = torch.maximum(enter_x, enter_y).clamp(min=0)
    t1 = torch.minimum(leave_x, leave_y).clamp(max=1)
    span = torch.where(~outside & (t1 > t0), t1 - t0, torch.zeros_like(t0))
    # cross(p + t0 d, p + t1 d) = (t1 - t0) cross(p, d)
    area = 0.5 * (span * (px * dy - py * dx)).sum(-1)
    return area, (span * dx).sum(-1), (span * dy).sum(-1), on_side


def _rect_intersection_area(a, b):
    """Area of overlap of rectangles ``a[k]`` and ``b[k]`` (``(P, 5)`` each, or broadcastable).

    Green's theorem: the area is the sum of ``cross(x0, x1) / 2`` over the boundary of the overlap,
    which is the part of a's edges inside b plus the part of b's edges inside a. Each part is a
    Liang-Barsky clip in the other box's own frame, where that box is axis-aligned. Edges of a and b
    that lie on one line (within rounding) would be counted twice; they are decided once, in b's
    frame: a's edge counts if the two run the same way (the boxes lie on the same side), and b's never.
    """
    a, b = torch.broadcast_tensors(a, b)
    phi = torch.deg2rad(a[:, 4] - b[:, 4])
    cos_phi, sin_phi = torch.cos(phi), torch.sin(phi)
    angle_b = torch.deg2rad(b[:, 4])
    cos_b, sin_b = torch.cos(angle_b), torch.sin(angle_b)
    dx, dy = a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]
    ax, ay = dx * cos_b + dy * sin_b, -dx * sin_b + dy * cos_b  # a's centre in b's frame
    bx, by = -(ax * cos_phi + ay * sin_phi), ax * sin_phi - ay * cos_phi  # b's centre in a's frame
    ha, hb = a[:, 2:4] / 2, b[:, 2:4] / 2
    scale = ha.sum(-1) + hb.sum(-1) + ax.abs() + ay.abs()
    part_a, _, _, on_side = _box_edges(ax, ay, cos_phi, sin_phi, ha, hb, scale)
    # Edge k of a box lies on its side (k + 2) % 4: b's edge k is shared when a's edge lies on b's side k + 2.
    shared = on_side.any(1).roll(2, -1)
    part_b, step_x, step_y, _ = _box_edges(bx, by, cos_phi, -sin_phi, hb, ha, scale, shared)
    # Both parts need one origin. cross() is rotation-invariant, and moving the origin from a's
    # centre to b's adds cross(c, R step) / 2 over b's clipped edges (c: a's centre in b's frame,
    # R: a's frame to b's).
    rx, ry = step_x * cos_phi - step_y * sin_phi, step_x * sin_phi + step_y * cos_phi
    return (part_a + part_b + 0.5 * (ax * ry - ay * rx)).clamp(min=0)


def _ellipse_intersection_area(a, b, n):
    """Area of overlap of ellipses ``a[k]`` and ``b[k]``: ``a`` exact, ``b`` an equal-area ``n``-gon."""
    a, b = torch.broadcast_tensors(a, b)
    phi = torch.deg2rad(b[:, 4] - a[:, 4])[:, None]
    cos_phi, sin_phi = torch.cos(phi), torch.sin(phi)
    angle_a = torch.deg2rad(a[:, 4])
    cos_a, sin_a = torch.cos(angle_a), torch.sin(angle_a)
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    ox, oy = (dx * cos_a + dy * sin_a)[:, None], (-dx * sin_a + dy * cos_a)[:, None]  # b's centre, a's frame
    t = torch.arange(n, dtype=a.dtype, device=a.device) * (2 * math.pi / n)
    grow = math.sqrt((2 * math.pi / n) / math.sin(2 * math.pi / n))  # n-gon area = ellipse area
    cu, sv = grow * (b[:, 2:3] / 2) * torch.cos(t), grow * (b[:, 3:4] / 2) * torch.sin(t)
    # b's n-gon in a's frame, scaled so that a is the unit disk.
    px = (ox + cu * cos_phi - sv * sin_phi) * (2 / a[:, 2:3])
    py = (oy + cu * sin_phi + sv * cos_phi) * (2 / a[:, 3:4])
    qx, qy = px.roll(-1, 1), py.roll(-1, 1)
    dx, dy = qx - px, qy - py
    # Where p + s d crosses the unit circle: |d|^2 s^2 + 2 (p.d) s + |p|^2 - 1 = 0.
    dd = (dx * dx + dy * dy).clamp(min=torch.finfo(a.dtype).tiny)
    pd = px * dx + py * dy
    disc = pd * pd - dd * (px * px + py * py - 1)
    root = disc.clamp(min=0).sqrt()
    meets = disc > 0
    zero = torch.zeros_like(dd)
    s1 = torch.where(meets, (-pd - root) / dd, zero).clamp(0, 1)
    s2 = torch.where(meets, (-pd + root) / dd, zero).clamp(0, 1)
    x1, y1, x2, y2 = px + s1 * dx, py + s1 * dy, px + s2 * dx, py + s2 * dy
    # Outside the disk the triangle (0, p, q) keeps a sector: angle / 2; inside, its chord part.
    sector_in = torch.atan2(px * y1 - py * x1, px * x1 + py * y1)
    sector_out = torch.atan2(x2 * qy - y2 * qx, x2 * qx + y2 * qy)
    area_unit = 0.5 * (sector_in + (x1 * y2 - y1 * x2) + sector_out).sum(-1).abs()
    return area_unit * (a[:, 2] * a[:, 3] / 4)


class _Shape(NamedTuple):
    intersection: Callable  # (a (P, 5), b (P, 5)) -> overlap area (P,)
    area: Callable  # (r (P, 5)) -> area (P,)
    half_extent: Callable  # (r (P, 5)) -> half width and height of the axis-aligned bounding box (P, 2)


def _rectangle():
    def half_extent(r):
        c, s = torch.cos(torch.deg2rad(r[:, 4])).abs(), torch.sin(torch.deg2rad(r[:, 4])).abs()
        return 0.5 * torch.stack([c * r[:, 2] + s * r[:, 3], s * r[:, 2] + c * r[:, 3]], -1)

    return _Shape(_rect_intersection_area, lambda r: r[:, 2] * r[:, 3], half_extent)


def _ellipse(n):
    def half_extent(r):
        c, s = torch.cos(torch.deg2rad(r[:, 4])), torch.sin(torch.deg2rad(r[:, 4]))
        a, b = r[:, 2] / 2, r[:, 3] / 2
        return torch.stack([torch.hypot(a * c, b * s), torch.hypot(a * s, b * c)], -1)

    return _Shape(lambda a, b: _ellipse_intersection_area(a, b, n), lambda r: (math.pi / 4) * r[:, 2] * r[:, 3], half_extent)


def _pairwise(a, b, shape):
    """IoU of ``a[k]`` with ``b[k]``, in chunks that bound memory."""
    out = a.new_zeros(a.shape[0])
    for start in range(0, a.shape[0], _PAIR_CHUNK):
        sa, sb = a[start : start + _PAIR_CHUNK], b[start : start + _PAIR_CHUNK]
        inter = shape.intersection(sa, sb)
        union = shape.area(sa) + shape.area(sb) - inter
        out[start : start + _PAIR_CHUNK] = torch.where(
            union > 0, inter / union.clamp(min=torch.finfo(a.dtype).tiny), torch.zeros_like(inter)
        )
    return out


def _candidate_pairs(a, b, shape, iou_above=None):
    """Index pairs ``(i, j)`` whose axis-aligned bounding boxes overlap: the only pairs with IoU > 0.

    With ``iou_above``, only the pairs whose IoU can exceed it, by the bound
    ``IoU <= m / (A_a + A_b - m)`` with ``m = min(A_a, A_b, bounding-box overlap area)``; the bound
    is returned too (else ``None``), to test the likeliest pairs first.
    """
    ea, eb = shape.half_extent(a), shape.half_extent(b)
    rows = max(1, (1 << 21) // max(1, b.shape[0]))  # bounds the dense (rows, M) tests
    found_i, found_j = [], []
    for start in range(0, a.shape[0], rows):
        sa, se = a[start : start + rows], ea[start : start + rows]
        meet = (sa[:, None, 0] - b[None, :, 0]).abs() <= se[:, None, 0] + eb[None, :, 0]
        meet &= (sa[:, None, 1] - b[None, :, 1]).abs() <= se[:, None, 1] + eb[None, :, 1]
        i, j = meet.nonzero(as_tuple=True)
        found_i.append(i + start)
        found_j.append(j)
    i, j = torch.cat(found_i), torch.cat(found_j)
    if iou_above is None:
        return i, j, None
    ei, ej = ea[i], eb[j]
    side = torch.minimum(ei + ej - (a[i, 0:2] - b[j, 0:2]).abs(), 2 * torch.minimum(ei, ej))
    area_i, area_j = shape.area(a[i]), shape.area(b[j])
    best = torch.minimum(side[:, 0] * side[:, 1], torch.minimum(area_i, area_j))
    bound = best / (area_i + area_j - best).clamp(min=torch.finfo(a.dtype).tiny)
    keep = bound > iou_above
    return i[keep], j[keep], bound[keep]


def _matrix(a, b, shape):
    out = a.new_zeros((a.shape[0], b.shape[0]))
    if out.numel():
        i, j, _ = _candidate_pairs(a, b, shape)
        out[i, j] = _pairwise(a[i], b[j], shape)
    return out


def _check_pairwise(a, b):
    a, b = _as_rboxes(a, "a"), _as_rboxes(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"pairwise IoU needs a and b of one shape, got {tuple(a.shape)} and {tuple(b.shape)}")
    return a, b.to(dtype=a.dtype)


def rbox_iou_pairwise(a, b):
    """IoU ``(N,)`` of rotated rectangles ``a[k]`` and ``b[k]``, both ``(N, 5)``."""
    return _pairwise(*_check_pairwise(a, b), _rectangle())


def rbox_iou_matrix(a, b):
    """IoU ``(N, M)`` of every rotated rectangle of ``a (N, 5)`` with every one of ``b (M, 5)``."""
    a = _as_rboxes(a, "a")
    return _matrix(a, _as_rboxes(b, "b").to(dtype=a.dtype), _rectangle())


def ellipse_iou_pairwise(a, b, n=64):
    """IoU ``(N,)`` of the ellipses inscribed in rboxes ``a[k]`` and ``b[k]`` (error < 1e-4 at n = 64)."""
    return _pairwise(*_check_pairwise(a, b), _ellipse(n))


def ellipse_iou_matrix(a, b, n=64):
    """IoU ``(N, M)`` of every ellipse of ``a (N, 5)`` with every one of ``b (M, 5)`` (error < 1e-4 at n = 64)."""
    a = _as_rboxes(a, "a")
    return _matrix(a, _as_rboxes(b, "b").to(dtype=a.dtype), _ellipse(n))


def rotated_nms(rboxes, scores, iou_threshold, shape="rectangle", block=256):
    """Greedy NMS: indices (``LongTensor``, by falling score) of the boxes kept from ``rboxes (N, 5)``.

    The result is exactly greedy NMS: visit boxes by falling score (ties in input order), keep a box
    unless a kept box overlaps it with IoU > ``iou_threshold``. It is computed a block of the next
    ``block`` surviving boxes at a time, so that the IoU kernel runs a few times on many pairs rather
    than once per kept box: greedy within the block (on its pairwise IoU), then every later box is
    tested against the block's kept boxes -- first against the one most likely to suppress it, then,
    if it survives, against the rest. A bounding-box bound on the IoU keeps pairs that cannot exceed
    the threshold from the kernel. ``shape`` is ``"rectangle"`` or ``"ellipse"``; run it per class.
    """
    if shape == "rectangle":
        spec = _rectangle()
    elif shape == "ellipse":
        spec = _ellipse(64)
    else:
        raise ValueError(f"shape must be 'rectangle' or 'ellipse', got {shape!r}")
    boxes = _as_rboxes(rboxes, "rboxes")
    scores = torch.as_tensor(scores, device=boxes.device)
    if scores.shape != boxes.shape[:1]:
        raise ValueError(f"scores must have shape ({boxes.shape[0]},), got {tuple(scores.shape)}")
    order = torch.argsort(scores, descending=True, stable=True)
    boxes = boxes[order]
    alive = torch.ones(boxes.shape[0], dtype=torch.bool, device=boxes.device)
    kept = []
    start = 0
    while True:
        survivors = alive[start:].nonzero().squeeze(1) + start
        if survivors.numel() == 0:
            break
        head, rest = survivors[:block], survivors[block:]
        # Greedy inside the block, on the IoU of its pairs (i before j).
        i, j, _ = _candidate_pairs(boxes[head], boxes[head], spec, iou_threshold)
        later = i < j
        i, j = i[later], j[later]
        over = _pairwise(boxes[head[i]], boxes[head[j]], spec) > iou_threshold
        greedy = _greedy(head.numel(), i[over].tolist(), j[over].tolist())
        head_kept = head[torch.tensor(greedy, dtype=torch.long, device=head.device)]
        kept.append(head_kept)
        if rest.numel():
            alive[rest[_suppressed(boxes[head_kept], boxes[rest], spec, iou_threshold)]] = False
        start = int(head[-1]) + 1
    if not kept:
        return torch.empty(0, dtype=torch.long, device=boxes.device)
    return order[torch.cat(kept)]


def _suppressed(kept, rest, spec, iou_threshold):
    """Indices into ``rest`` of the boxes that some box of ``kept`` overlaps above the threshold."""
    i, j, bound = _candidate_pairs(kept, rest, spec, iou_threshold)
    if j.numel() == 0:
        return j
    # Round 1: each box against its likeliest suppressor (largest bound); most fall here.
    by_bound = bound.argsort(descending=True)
    by_box = j[by_bound].argsort(stable=True)
    pairs = by_bound[by_box]
    first = torch.ones_like(pairs, dtype=torch.bool)
    first[1:] = j[pairs[1:]] != j[pairs[:-1]]
    lead = pairs[first]
    hit = _pairwise(kept[i[lead]], rest[j[lead]], spec) > iou_threshold
    dropped = torch.zeros(rest.shape[0], dtype=torch.bool, device=rest.device)
    dropped[j[lead[hit]]] = True
    # Round 2: the survivors against their other candidates.
    others = pairs[~first]
    others = others[~dropped[j[others]]]
    if others.numel():
        hit = _pairwise(kept[i[others]], rest[j[others]], spec) > iou_threshold
        dropped[j[others[hit]]] = True
    return dropped.nonzero().squeeze(1)


def _greedy(n, first, second):
    """Greedy suppression over ``n`` boxes in order, given the overlapping pairs ``first[k] < second[k]``."""
    suppressors = [[] for _ in range(n)]
    for a, b in zip(first, second):
        suppressors[b].append(a)
    alive = [True] * n
    for b in range(n):
        alive[b] = not any(alive[a] for a in suppressors[b])
    return [k for k in range(n) if alive[k]]
