"""Vectorised IoU of rotated rectangles and ellipses, and rotated NMS (torch, any device).

Rectangles: by Green's theorem the overlap area is a sum over its boundary, which consists of
the parts of each rectangle's edges inside the other, found by clipping in the second box's frame
where it is axis-aligned. Exact up to rounding, with no sorting and fixed-size arrays (see
``_rect_intersection_area`` for nearly parallel and collinear edges).

Ellipses: IoU is unchanged by an affine map, so map ellipse ``a`` onto the unit disk and ellipse
``b`` with it. The overlap of the disk and ``b`` is a sum over ``n`` arcs of ``b``: each arc's fan
triangle ``(0, arc)`` keeps a circular sector where the arc is outside the disk and the exact arc
integral where it is inside. The crossings are found on each arc's chord and refined on the arc by
Newton's method, so the result is exact unless an arc crosses the circle twice between chord
crossings it cannot see (near-tangent pairs, coarse ``n``): against shapely on 2048-gons, with
size ratios up to 300 and near-coincident pairs, the IoU error is below 1e-4 at ``n = 32`` and at
rounding level from ``n = 64`` (the default; NMS uses 32).

Work is done in the boxes' own frames, so float32 keeps its precision far from the image origin;
coordinates are kept as separate x and y arrays (torch reduces tiny trailing dimensions slowly).
Pairs whose axis-aligned bounding boxes miss each other are never sent to a kernel. These
functions compute values for NMS, evaluation and anchor matching; they are not meant for
back-propagation.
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


def _rect_intersection_area(a, b):
    """Area of overlap of rectangles ``a[k]`` and ``b[k]`` (``(P, 5)`` each, or broadcastable).

    Green's theorem: the area is the sum of ``cross(x0, x1) / 2`` over the overlap's boundary, which
    is the part of a's edges inside b plus the part of b's sides inside a. All of it is computed in
    b's frame, where b is the box ``|x| <= hx, |y| <= hy``: a's edges are clipped to the box by
    slabs (Liang-Barsky), and b's sides by a's four half-planes, from the same differences
    ``hx - x`` etc., so that the two parts agree on every crossing even where edges are nearly
    parallel and a crossing is ill-conditioned. A side of b at ``x = hx`` inside a from ``s0`` to
    ``s1`` (fractions of its length) adds ``hx hy (s1 - s0)``.

    Edges of a and b on one line (within rounding) would be counted twice: a's edge counts when the
    two run the same way (a and b on the same side of the line), without clipping by that side, and
    is dropped when they run opposite ways; b's side is dropped either way.
    """
    a, b = torch.broadcast_tensors(a, b)
    eps = torch.finfo(a.dtype).eps
    phi = torch.deg2rad(a[:, 4] - b[:, 4])[:, None]
    cos_phi, sin_phi = torch.cos(phi), torch.sin(phi)
    angle_b = torch.deg2rad(b[:, 4])
    cos_b, sin_b = torch.cos(angle_b), torch.sin(angle_b)
    dx, dy = a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]
    ax, ay = (dx * cos_b + dy * sin_b)[:, None], (-dx * sin_b + dy * cos_b)[:, None]  # a's centre, b's frame
    hu, hv = a[:, 2:3] / 2, a[:, 3:4] / 2
    hx, hy = b[:, 2:3] / 2, b[:, 3:4] / 2
    # a's corners (cv2.boxPoints order: positive orientation) and edges p + t d, t in [0, 1].
    su = a.new_tensor([-1.0, -1.0, 1.0, 1.0])
    sv = a.new_tensor([1.0, -1.0, -1.0, 1.0])
    px = ax + hu * cos_phi * su - hv * sin_phi * sv
    py = ay + hu * sin_phi * su + hv * cos_phi * sv
    ex, ey = px.roll(-1, 1) - px, py.roll(-1, 1) - py
    # Signed distances of a's corners inside each side of b: x = +hx, y = +hy, x = -hx, y = -hy.
    n0, n1, n2, n3 = hx - px, hy - py, hx + px, hy + py
    tau = (64 * eps) * torch.hypot(ex, ey)
    delta = (64 * eps) * (hu + hv + hx + hy + ax.abs() + ay.abs())
    par_x, par_y = ex.abs() <= tau, ey.abs() <= tau  # edge parallel to b's x = const / y = const sides
    on0, on2 = par_x & (n0.abs() <= delta), par_x & (n2.abs() <= delta)
    on1, on3 = par_y & (n1.abs() <= delta), par_y & (n3.abs() <= delta)

    # Part a: a's edges clipped to the box. b's sides run +y, -x, -y, +x (positive orientation).
    inf = torch.full_like(px, math.inf)
    inv_x = 1 / torch.where(par_x, torch.ones_like(ex), ex)
    inv_y = 1 / torch.where(par_y, torch.ones_like(ey), ey)
    tx0, tx2, ty1, ty3 = n0 * inv_x, -n2 * inv_x, n1 * inv_y, -n3 * inv_y
    enter = torch.maximum(
        torch.where(par_x, -inf, torch.minimum(tx0, tx2)), torch.where(par_y, -inf, torch.minimum(ty1, ty3))
    ).clamp(min=0)
    leave = torch.minimum(
        torch.where(par_x, inf, torch.maximum(tx0, tx2)), torch.where(par_y, inf, torch.maximum(ty1, ty3))
    ).clamp(max=1)
    outside = (par_x & ~(on0 | on2) & ((n0 < 0) | (n2 < 0))) | (par_y & ~(on1 | on3) & ((n1 < 0) | (n3 < 0)))
    outside |= (on0 & (ey < 0)) | (on2 & (ey > 0)) | (on1 & (ex > 0)) | (on3 & (ex < 0))
    span = torch.where(~outside & (leave > enter), leave - enter, torch.zeros_like(px))
    part_a = 0.5 * (span * (px * ey - py * ex)).sum(-1)  # cross(p + t0 d, p + t1 d) = (t1 - t0) cross(p, d)

    # Part b: side j of b, X0 + s D with s in [0, 1], is inside a's edge i where f0 + s g >= 0,
    # f0 = cross(d_i, X0 - p_i), g = cross(d_i, D).
    f0 = torch.stack([-ex * n3 - ey * n0, ex * n1 - ey * n0, ex * n1 + ey * n2, -ex * n3 + ey * n2], 1)
    g = torch.stack([2 * hy * ex, 2 * hx * ey, -2 * hy * ex, -2 * hx * ey], 1)  # (P, side, edge)
    par = torch.stack([par_x, par_y, par_x, par_y], 1)
    ratio = -f0 / torch.where(par, torch.ones_like(g), g)
    inf = torch.full_like(ratio, math.inf)
    s0 = torch.where(~par & (g > 0), ratio, -inf).amax(-1).clamp(min=0)
    s1 = torch.where(~par & (g < 0), ratio, inf).amin(-1).clamp(max=1)
    shared = torch.stack([on0.any(1), on1.any(1), on2.any(1), on3.any(1)], 1)
    side_out = (par & (f0 < 0)).any(-1) | shared
    fraction = torch.where(~side_out & (s1 > s0), s1 - s0, torch.zeros_like(s0))
    part_b = hx[:, 0] * hy[:, 0] * fraction.sum(-1)
    return (part_a + part_b).clamp(min=0)


def _ellipse_intersection_area(a, b, n):
    """Area of overlap of the ellipses of rboxes ``a[k]`` and ``b[k]`` (``(P, 5)``, or broadcastable).

    In a's frame scaled to the unit disk, b is ``x(t) = c + A cos t + B sin t``, cut into ``n`` arcs
    at equal steps of ``t``. Each arc contributes the part of its fan triangle ``(0, arc)`` inside
    the disk: a sector where the arc is outside, the exact arc integral ``1/2 int cross(x, dx)``
    where it is inside. Where an arc crosses the circle is found on its chord (a quadratic), then
    refined on the arc itself by Newton's method.
    """
    a, b = torch.broadcast_tensors(a, b)
    tiny = torch.finfo(a.dtype).tiny
    phi = torch.deg2rad(b[:, 4] - a[:, 4])
    cos_phi, sin_phi = torch.cos(phi), torch.sin(phi)
    angle_a = torch.deg2rad(a[:, 4])
    cos_a, sin_a = torch.cos(angle_a), torch.sin(angle_a)
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    kx, ky = 2 / a[:, 2], 2 / a[:, 3]  # pixels of a's frame -> unit disk
    cx, cy = (dx * cos_a + dy * sin_a) * kx, (-dx * sin_a + dy * cos_a) * ky
    Ax, Ay = (b[:, 2] / 2) * cos_phi * kx, (b[:, 2] / 2) * sin_phi * ky
    Bx, By = -(b[:, 3] / 2) * sin_phi * kx, (b[:, 3] / 2) * cos_phi * ky
    cx, cy, Ax, Ay, Bx, By = (v[:, None] for v in (cx, cy, Ax, Ay, Bx, By))
    step = 2 * math.pi / n
    t = torch.arange(n, dtype=a.dtype, device=a.device) * step
    cos_t, sin_t = torch.cos(t), torch.sin(t)
    px, py = cx + Ax * cos_t + Bx * sin_t, cy + Ay * cos_t + By * sin_t  # arc ends
    qx, qy = px.roll(-1, 1), py.roll(-1, 1)
    ex, ey = qx - px, qy - py
    # Chord p + s e meets the unit circle where |e|^2 s^2 + 2 (p.e) s + |p|^2 - 1 = 0.
    ee = (ex * ex + ey * ey).clamp(min=tiny)
    pe = px * ex + py * ey
    disc = pe * pe - ee * (px * px + py * py - 1)
    root = disc.clamp(min=0).sqrt()
    meets = disc > 0
    zero = torch.zeros_like(ee)
    s1 = torch.where(meets, (-pe - root) / ee, zero).clamp(0, 1)
    s2 = torch.where(meets, (-pe + root) / ee, zero).clamp(0, 1)
    # Arcs whose chord lies wholly inside (s = 0..1) or outside count whole: the arc integral, or
    # the sector. The few the circle crosses (about 4 per pair) are refined on the arc itself.
    cross_ab, cross_cb, cross_ca = Ax * By - Ay * Bx, cx * By - cy * Bx, cx * Ay - cy * Ax
    cos_next, sin_next = torch.cos(t + step), torch.sin(t + step)
    whole_arc = cross_ab * step + cross_cb * (sin_next - sin_t) + cross_ca * (cos_next - cos_t)
    whole_sector = torch.atan2(px * qy - py * qx, px * qx + py * qy)
    inside = (s1 == 0) & (s2 == 1)
    area = 0.5 * torch.where(inside, whole_arc, whole_sector)  # per arc, unit-disk frame
    inner1, inner2 = (s1 > 0) & (s1 < 1), (s2 > 0) & (s2 < 1)
    flat = (inner1 | inner2).view(-1).nonzero().squeeze(1)
    if flat.numel():
        rows, cols = flat // n, flat % n
        geom = [v[rows, 0] for v in (cx, cy, Ax, Ay, Bx, By)]
        lo = t[cols]
        hi = lo + step

        def on_arc(tau):
            c, s = torch.cos(tau), torch.sin(tau)
            x = geom[0] + geom[2] * c + geom[4] * s
            y = geom[1] + geom[3] * c + geom[5] * s
            return x, y, c, s, -geom[2] * s + geom[4] * c, -geom[3] * s + geom[5] * c

        def newton(tau):
            for _ in range(3):
                x, y, _, _, vx, vy = on_arc(tau)
                slope = 2 * (x * vx + y * vy)
                ok = slope.abs() > tiny
                tau = torch.where(ok, tau - (x * x + y * y - 1) / torch.where(ok, slope, torch.ones_like(slope)), tau)
                tau = torch.minimum(torch.maximum(tau, lo), hi)
            return tau

        def crossing(s):
            s = s.view(-1)[flat]
            end = torch.where(s > 0.5, hi, lo)
            return torch.where((s > 0) & (s < 1), newton(lo + s * step), end)

        r1, r2 = crossing(s1), crossing(s2)
        r1, r2 = torch.minimum(r1, r2), torch.maximum(r1, r2)
        mx, my, _, _, _, _ = on_arc((r1 + r2) / 2)
        empty = mx * mx + my * my > 1  # the chord dipped into the disk, the arc does not
        r1, r2 = torch.where(empty, lo, r1), torch.where(empty, lo, r2)
        x1, y1, c1, n1, _, _ = on_arc(r1)
        x2, y2, c2, n2, _, _ = on_arc(r2)
        p_x, p_y = px.view(-1)[flat], py.view(-1)[flat]
        q_x, q_y = qx.view(-1)[flat], qy.view(-1)[flat]
        part = (
            torch.atan2(p_x * y1 - p_y * x1, p_x * x1 + p_y * y1)
            + cross_ab[rows, 0] * (r2 - r1) + cross_cb[rows, 0] * (n2 - n1) + cross_ca[rows, 0] * (c2 - c1)
            + torch.atan2(x2 * q_y - y2 * q_x, x2 * q_x + y2 * q_y)
        )
        area.view(-1)[flat] = 0.5 * part
    return area.sum(-1).abs() / (kx * ky)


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

    def area(r):
        return (math.pi / 4) * r[:, 2] * r[:, 3]

    return _Shape(lambda a, b: _ellipse_intersection_area(a, b, n), area, half_extent)


def _shape(name, n):
    """The IoU kernels of the named shape: "rectangle", or "ellipse" with ``n`` arcs (the one dispatch on it)."""
    if name == "rectangle":
        return _rectangle()
    if name == "ellipse":
        return _ellipse(n)
    raise ValueError(f"shape must be 'rectangle' or 'ellipse', got {name!r}")


def _pairwise(a, b, shape):
    """IoU of ``a[k]`` with ``b[k]``, in chunks that bound memory."""
    out = a.new_zeros(a.shape[0])
    for start in range(0, a.shape[0], _PAIR_CHUNK):
        sa, sb = a[start : start + _PAIR_CHUNK], b[start : start + _PAIR_CHUNK]
        area_a, area_b = shape.area(sa), shape.area(sb)
        inter = torch.where((area_a > 0) & (area_b > 0), shape.intersection(sa, sb), torch.zeros_like(area_a))
        union = area_a + area_b - inter
        out[start : start + _PAIR_CHUNK] = torch.where(
            union > 0, inter / union.clamp(min=torch.finfo(a.dtype).tiny), torch.zeros_like(inter)
        )
    return out


def _candidate_pairs(a, b, shape, iou_above=None, pairs=None):
    """Index pairs ``(i, j)`` whose axis-aligned bounding boxes overlap: the only pairs with IoU > 0.

    With ``iou_above``, only the pairs whose IoU can exceed it, by the bound
    ``IoU <= m / (A_a + A_b - m)`` with ``m = min(A_a, A_b, bounding-box overlap area)``; the bound
    is returned too (else ``None``), to test the likeliest pairs first. ``pairs`` = ``(i, j)``: only
    among these, instead of every pair.
    """
    ea, eb = shape.half_extent(a), shape.half_extent(b)
    if pairs is not None:
        i, j = pairs
        meet = ((a[i, 0:2] - b[j, 0:2]).abs() <= ea[i] + eb[j]).all(dim=1)
        i, j = i[meet], j[meet]
    else:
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
    return shape_iou_matrix(a, b, "rectangle")


def ellipse_iou_pairwise(a, b, n=64):
    """IoU ``(N,)`` of the ellipses inscribed in rboxes ``a[k]`` and ``b[k]``; ``n`` arcs (see above)."""
    return _pairwise(*_check_pairwise(a, b), _ellipse(n))


def ellipse_iou_matrix(a, b, n=64):
    """IoU ``(N, M)`` of every ellipse of ``a (N, 5)`` with every one of ``b (M, 5)``; ``n`` arcs (see above)."""
    return shape_iou_matrix(a, b, "ellipse", n)


def shape_iou_matrix(a, b, shape, n=64):
    """IoU ``(N, M)`` of rboxes ``a (N, 5)`` and ``b (M, 5)`` as the named shape, "rectangle" or "ellipse"
    (``n`` arcs for an ellipse)."""
    spec = _shape(shape, n)
    a = _as_rboxes(a, "a")
    return _matrix(a, _as_rboxes(b, "b").to(dtype=a.dtype), spec)


def overlapped_above(rboxes, others, iou_threshold, shape="rectangle", n=64, pairs=None):
    """``(N,)`` bool: which of ``rboxes (N, 5)`` some box of ``others (M, 5)`` overlaps with IoU >
    ``iou_threshold``; the same as ``shape_iou_matrix(rboxes, others, shape, n).max(1) > iou_threshold``, but
    the bounding-box bound keeps pairs that cannot pass from the kernel, which then runs once on the rest.
    ``pairs`` = ``(i, j)`` index tensors: ask only of these pairs (such as each box with the others of its own
    image in a batch), as if the IoU of every other pair were 0."""
    spec = _shape(shape, n)
    boxes = _as_rboxes(rboxes, "rboxes")
    others = _as_rboxes(others, "others").to(boxes)
    out = torch.zeros(boxes.shape[0], dtype=torch.bool, device=boxes.device)
    if boxes.shape[0] and others.shape[0]:
        i, j, _ = _candidate_pairs(boxes, others, spec, iou_threshold, pairs)
        out[i[_pairwise(boxes[i], others[j], spec) > iou_threshold]] = True
    return out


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
    spec = _shape(shape, 32)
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


def _gaussian(boxes):
    """Each rbox as the Gaussian of a uniform density on it: centre ``(x, y)`` and covariance entries
    ``(a, b, c)`` = var x, var y, cov xy (a side of length ``w`` has variance ``w^2 / 12``)."""
    phi = torch.deg2rad(boxes[:, 4])
    cos, sin = torch.cos(phi), torch.sin(phi)
    vw, vh = boxes[:, 2] ** 2 / 12, boxes[:, 3] ** 2 / 12
    return boxes[:, 0], boxes[:, 1], vw * cos**2 + vh * sin**2, vw * sin**2 + vh * cos**2, (vw - vh) * cos * sin


def _probiou(g1, g2, eps):
    """ProbIoU of Gaussians ``g1``, ``g2`` (as :func:`_gaussian` gives them; their entries broadcast)."""
    (x1, y1, a1, b1, c1), (x2, y2, a2, b2, c2) = g1, g2
    sa, sb, sc = a1 + a2, b1 + b2, c1 + c2
    det = sa * sb - sc**2
    dx, dy = x1 - x2, y1 - y2
    mahalanobis = (sb * dx**2 + sa * dy**2 - 2 * sc * dx * dy) / (det + eps)
    det1, det2 = (a1 * b1 - c1**2).clamp(min=0), (a2 * b2 - c2**2).clamp(min=0)
    bhattacharyya = (mahalanobis / 4 + torch.log(det / (4 * torch.sqrt(det1 * det2) + eps) + eps) / 2).clamp(eps, 100)
    return 1 - torch.sqrt(1 - torch.exp(-bhattacharyya) + eps)


def probiou_matrix(a, b, eps=1e-7):
    """Probabilistic IoU ``(N, M)`` of rboxes: 1 - the Hellinger distance of their Gaussians (ProbIoU,
    Llerena et al. 2021), the overlap Ultralytics' OBB models are trained and post-processed with.

    The Bhattacharyya distance ``B = dm^T S^-1 dm / 4 + ln(det S / (4 sqrt(det S1 det S2))) / 2`` with
    ``S = S1 + S2``, clamped to [eps, 100]; IoU = ``1 - sqrt(1 - exp(-B))``. It is 1 for equal boxes and
    falls smoothly with distance, and it exceeds the exact IoU of partly overlapping boxes.
    """
    a, b = _as_rboxes(a, "a"), _as_rboxes(b, "b")
    return _probiou([v[:, None] for v in _gaussian(a)], [v[None, :] for v in _gaussian(b)], eps)


def probiou_pairwise(a, b, eps=1e-7):
    """ProbIoU ``(N,)`` of ``a[i]`` with ``b[i]`` (:func:`probiou_matrix`'s diagonal, without the matrix);
    differentiable, so the loss can train boxes towards it. A box's Gaussian does not change when it turns
    by 180 deg, nor a square's by 90 or a circle's at all, so the angle's periods need no special case."""
    a, b = _as_rboxes(a, "a"), _as_rboxes(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"a and b must hold the same number of rboxes, got {tuple(a.shape)} and {tuple(b.shape)}")
    return _probiou(_gaussian(a), _gaussian(b), eps)


def fast_nms(rboxes, scores, iou_threshold, block=512):
    """Fast NMS (Bolya et al. 2019) on :func:`probiou_matrix`: indices (by falling score, ties in input
    order) of the boxes that no higher-scoring box overlaps above the threshold -- suppressed or not, unlike
    greedy :func:`rotated_nms`. Ultralytics' OBB predict keeps its boxes so; computed ``block`` at a time."""
    boxes = _as_rboxes(rboxes, "rboxes")
    order = torch.argsort(torch.as_tensor(scores, device=boxes.device), descending=True, stable=True)
    boxes = boxes[order]
    dropped = torch.zeros(boxes.shape[0], dtype=torch.bool, device=boxes.device)
    for start in range(0, boxes.shape[0], block):
        later = torch.arange(start, min(start + block, boxes.shape[0]), device=boxes.device)
        over = probiou_matrix(boxes[: later[-1]], boxes[later]) > iou_threshold  # (earlier, block)
        over &= torch.arange(int(later[-1]), device=boxes.device)[:, None] < later[None, :]
        dropped[later] = over.any(dim=0)
    return order[~dropped]
