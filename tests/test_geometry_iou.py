"""IoU of polygons, rotated rectangles and ellipses, and rotated NMS, against shapely."""

import math

import numpy as np
import pytest
import torch
from shapely import affinity
from shapely.geometry import Point, Polygon

import synthgen.geometry as g


def shapely_rect(r):
    return Polygon(g.rbox_to_polygon(r))


def shapely_ellipse(r):
    """Built by shapely itself (buffered point, scaled, rotated by the rbox angle, moved)."""
    unit = Point(0.0, 0.0).buffer(1.0, quad_segs=256)
    return affinity.translate(affinity.rotate(affinity.scale(unit, r[2] / 2, r[3] / 2), r[4]), r[0], r[1])


def shapely_iou(p, q):
    union = p.union(q).area
    return p.intersection(q).area / union if union > 0 else 0.0


def random_pairs(rng, n):
    def boxes():
        w = rng.uniform(2, 80, n)
        h = w * rng.uniform(0.1, 1, n)
        return np.stack([rng.uniform(0, 100, n), rng.uniform(0, 100, n), w, h, rng.uniform(-90, 90, n)], 1)

    a, b = boxes(), boxes()
    close = rng.random(n) < 0.5  # half of the pairs overlap: b is a jittered a, by 0.01% to 30%
    jitter = rng.normal(0, 1, (close.sum(), 5)) * 10.0 ** rng.uniform(-4, -0.5, (close.sum(), 1))
    b[close] = a[close] * (1 + jitter * [0, 0, 1, 1, 0]) + jitter * [20, 20, 0, 0, 30]
    return a, b


def edge_cases():
    base = np.array([300.0, 200.0, 40.0, 20.0, 0.0])
    e_u, e_v = g.rbox_axes(base)
    cases = [
        (base, base),  # identical
        (base, base + [200, 0, 0, 0, 0]),  # disjoint
        (base, base + [3, 2, -20, -10, 0]),  # contained
        (base, base + [40, 0, 0, 0, 0]),  # touching along a short side
        (base, base + [0, 20, 0, 0, 0]),  # touching along a long side
        (base, base + [0, 10, 0, 0, 0]),  # sharing three half-edges (same-side collinear edges)
        (base, base + [15, 10, -10, 0, 0]),
        (base, base + [5, 3, 0, 0, 1e-6]),  # near-parallel edges
        (base, base + [0, 0, 0, 0, 1e-6]),
        (base, [300.0, 200.0, 20.0, 40.0, 90.0]),  # the same box, other description
        (base, base + [0, 0, 0, 0, 90]),  # a cross
        ([300.0, 200.0, 30.0, 30.0, 0.0], [300.0, 200.0, 30.0, 30.0, 45.0]),  # square and diamond
        ([5000.0, 4000.0, 40.0, 20.0, 33.0], [5003.0, 4001.0, 40.0, 20.0, 33.0]),  # far from the origin
        (base, base * [1, 1, 1, 0, 1]),  # a degenerate box (zero height)
    ]
    for angle in (-90.0, -45.0, 30.0, 89.9999):
        r = base.copy()
        r[4] = angle
        e_u, e_v = g.rbox_axes(r)
        cases += [
            (r, r),
            (r, np.r_[r[:2] + 20 * e_v, r[2:]]),  # shared long edge, opposite sides
            (r, np.r_[r[:2] + 10 * e_v + 7 * e_u, r[2:]]),
            (r, np.r_[r[:2] + 5 * e_v, 20.0, 10.0, r[4]]),  # collinear edge, same side
        ]
    a, b = zip(*cases)
    return np.array(a, float), np.array(b, float)


# --- polygons and rectangles ----------------------------------------------------------------------


def test_polygon_iou_matches_shapely_for_convex_and_concave_subjects():
    rng = np.random.default_rng(0)
    for k in range(60):
        pts = rng.uniform(0, 50, (9, 2))
        hull = np.array(Polygon(pts).convex_hull.exterior.coords)[:-1]
        other = np.array(Polygon(rng.uniform(10, 60, (7, 2))).convex_hull.exterior.coords)[:-1]
        if k % 3 == 0:
            other = other[::-1]  # either orientation
        assert g.polygon_iou(hull, other) == pytest.approx(shapely_iou(Polygon(hull), Polygon(other)), abs=1e-9)
    concave = np.array([[0, 0], [40, 0], [40, 40], [20, 10], [0, 40]], float)  # a "W": concave subject
    square = np.array([[10, 5], [30, 5], [30, 35], [10, 35]], float)
    assert g.polygon_iou(concave, square) == pytest.approx(shapely_iou(Polygon(concave), Polygon(square)), abs=1e-9)
    assert g.polygon_iou(square, square + 100) == 0.0


def test_rbox_iou_numpy_and_torch_match_shapely_on_random_pairs_and_edge_cases():
    rng = np.random.default_rng(1)
    a, b = random_pairs(rng, 300)
    ea, eb = edge_cases()
    a, b = np.r_[a, ea], np.r_[b, eb]
    expected = np.array([shapely_iou(shapely_rect(x), shapely_rect(y)) for x, y in zip(a, b)])
    assert (expected == 0).sum() > 20 and (expected > 0.5).sum() > 20 and np.isclose(expected, 1).sum() >= 6
    numpy_iou = np.array([g.rbox_iou(x, y) for x, y in zip(a, b)])
    np.testing.assert_allclose(numpy_iou, expected, atol=1e-4)
    for dtype, atol in ((torch.float64, 1e-9), (torch.float32, 1e-4)):
        ta, tb = torch.tensor(a, dtype=dtype), torch.tensor(b, dtype=dtype)
        pairwise = g.rbox_iou_pairwise(ta, tb)
        assert pairwise.dtype == dtype
        np.testing.assert_allclose(pairwise.numpy(), expected, atol=atol)
        np.testing.assert_allclose(g.rbox_iou_pairwise(tb, ta).numpy(), expected, atol=atol)  # symmetric


def test_rbox_iou_matrix_matches_shapely():
    rng = np.random.default_rng(2)
    a, b = random_pairs(rng, 40)
    b = b[:25]
    expected = np.array([[shapely_iou(shapely_rect(x), shapely_rect(y)) for y in b] for x in a])
    got = g.rbox_iou_matrix(torch.tensor(a), torch.tensor(b))
    assert got.shape == (40, 25)
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-9)
    assert g.rbox_iou_matrix(torch.zeros((0, 5)), torch.tensor(b)).shape == (0, 25)


# --- ellipses ---------------------------------------------------------------------------------------


def circle_iou(r1, r2, d):
    """Exact IoU of two circles (radii r1, r2, centre distance d): the lens area formula."""
    if d >= r1 + r2:
        inter = 0.0
    elif d <= abs(r1 - r2):
        inter = math.pi * min(r1, r2) ** 2
    else:
        a1 = r1**2 * math.acos((d * d + r1 * r1 - r2 * r2) / (2 * d * r1))
        a2 = r2**2 * math.acos((d * d + r2 * r2 - r1 * r1) / (2 * d * r2))
        inter = a1 + a2 - 0.5 * math.sqrt((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2))
    return inter / (math.pi * (r1 * r1 + r2 * r2) - inter)


def test_ellipse_iou_is_exact_for_circles():
    rng = np.random.default_rng(3)
    for _ in range(40):
        r1, r2 = rng.uniform(5, 40, 2)
        d = rng.uniform(0, r1 + r2 + 5)
        a = [0.0, 0.0, 2 * r1, 2 * r1, rng.uniform(-90, 90)]
        b = [d * 0.6, d * 0.8, 2 * r2, 2 * r2, rng.uniform(-90, 90)]
        assert g.ellipse_iou(a, b) == pytest.approx(circle_iou(r1, r2, d), abs=1e-6)


def test_ellipse_iou_numpy_and_torch_match_shapely():
    rng = np.random.default_rng(4)
    a, b = random_pairs(rng, 150)
    ea, eb = edge_cases()
    a, b = np.r_[a, ea[:-1]], np.r_[b, eb[:-1]]  # no degenerate ellipse for shapely
    expected = np.array([shapely_iou(shapely_ellipse(x), shapely_ellipse(y)) for x, y in zip(a, b)])
    numpy_iou = np.array([g.ellipse_iou(x, y) for x, y in zip(a[:60], b[:60])])
    np.testing.assert_allclose(numpy_iou, expected[:60], atol=1e-4)
    for dtype in (torch.float64, torch.float32):
        got = g.ellipse_iou_pairwise(torch.tensor(a, dtype=dtype), torch.tensor(b, dtype=dtype))
        np.testing.assert_allclose(got.numpy(), expected, atol=1e-4)
    matrix = g.ellipse_iou_matrix(torch.tensor(a[:30]), torch.tensor(b[:20]))
    expected_matrix = np.array([[shapely_iou(shapely_ellipse(x), shapely_ellipse(y)) for y in b[:20]] for x in a[:30]])
    np.testing.assert_allclose(matrix.numpy(), expected_matrix, atol=1e-4)


def test_ellipse_iou_accuracy_on_hard_pairs():
    """The documented accuracy (< 1e-4 at n = 32, rounding level at n = 64) on hard pairs: size
    ratios up to 300, eccentric ellipses, centres near the other's boundary, near-coincident pairs."""
    rng = np.random.default_rng(5)
    n = 120

    def boxes():
        w = 10 ** rng.uniform(0, 2.5, n)
        h = w * 10 ** rng.uniform(-1.3, 0, n)
        return np.stack([rng.uniform(0, 100, n), rng.uniform(0, 100, n), w, h, rng.uniform(-90, 90, n)], 1)

    a, b = boxes(), boxes()
    t = rng.uniform(0, 2 * np.pi, n)
    e_u, e_v = g.rbox_axes(a)
    radial = rng.uniform(0.5, 1.3, n)
    along_u, along_v = radial * np.cos(t) * a[:, 2] / 2, radial * np.sin(t) * a[:, 3] / 2
    b[:, :2] = a[:, :2] + along_u[:, None] * e_u + along_v[:, None] * e_v
    b[:20] = a[:20] + rng.normal(0, 1e-3, (20, 5))  # nearly coincident
    fine = [Point(0.0, 0.0).buffer(1.0, quad_segs=2048)]

    def ellipse(r):
        return affinity.translate(affinity.rotate(affinity.scale(fine[0], r[2] / 2, r[3] / 2), r[4]), r[0], r[1])

    expected = np.array([shapely_iou(ellipse(x), ellipse(y)) for x, y in zip(a, b)])
    assert (expected > 0.99).sum() >= 15 and (expected < 0.05).sum() > 10
    ta, tb = torch.tensor(a), torch.tensor(b)
    for first, second in ((ta, tb), (tb, ta)):
        assert np.abs(g.ellipse_iou_pairwise(first, second, n=32).numpy() - expected).max() < 1e-4
        assert np.abs(g.ellipse_iou_pairwise(first, second, n=64).numpy() - expected).max() < 1e-6


# --- NMS ---------------------------------------------------------------------------------------------


def clustered_candidates(rng, n, objects):
    """Detector-like candidates: jittered copies of a few objects, random scores."""
    obj = np.stack(
        [rng.uniform(0, 300, objects), rng.uniform(0, 200, objects), rng.uniform(15, 60, objects),
         rng.uniform(8, 40, objects), rng.uniform(-90, 90, objects)], 1
    )
    boxes = obj[rng.integers(0, objects, n)]
    boxes[:, :2] += rng.normal(0, 0.1, (n, 2)) * boxes[:, 2:3]
    boxes[:, 2:4] *= np.exp(rng.normal(0, 0.15, (n, 2)))
    boxes[:, 4] += rng.normal(0, 8, n)
    return boxes, rng.permutation(n) / n


def naive_nms(boxes, scores, threshold, to_shapely):
    shapes = [to_shapely(b) for b in boxes]
    keep = []
    for i in np.argsort(-scores, kind="stable"):
        if all(shapely_iou(shapes[i], shapes[k]) <= threshold for k in keep):
            keep.append(i)
    return keep


@pytest.mark.parametrize("shape, to_shapely", [("rectangle", shapely_rect), ("ellipse", shapely_ellipse)])
def test_rotated_nms_equals_naive_greedy_nms(shape, to_shapely):
    rng = np.random.default_rng(6)
    for threshold, n, block in ((0.5, 150, 256), (0.3, 120, 7), (0.7, 150, 16)):
        boxes, scores = clustered_candidates(rng, n, 12)
        expected = naive_nms(boxes, scores, threshold, to_shapely)
        assert 12 <= len(expected) < n
        boxes_t = torch.tensor(boxes, dtype=torch.float32)
        got = g.rotated_nms(boxes_t, torch.tensor(scores), threshold, shape, block=block)
        assert got.dtype == torch.long
        assert got.tolist() == expected


@pytest.mark.parametrize("shape", ["rectangle", "ellipse"])
def test_overlapped_above_is_the_iou_matrix_thresholded(shape):
    rng = np.random.default_rng(11)
    boxes, _ = clustered_candidates(rng, 400, 10)
    boxes_t = torch.tensor(boxes, dtype=torch.float64)
    others = boxes_t[:6]  # some boxes overlap them far above and far below each threshold, some not at all
    for threshold in (0.1, 0.5, 0.8):
        expected = g.shape_iou_matrix(boxes_t, others, shape).max(dim=1).values > threshold
        got = g.overlapped_above(boxes_t, others, threshold, shape)
        assert 6 <= int(expected.sum()) < len(boxes) and torch.equal(got, expected)
    group, other_group = torch.arange(len(boxes)) % 2, torch.tensor([0, 1, 0, 1, 0, 1])  # two images' boxes
    i, j = torch.meshgrid(torch.arange(len(boxes)), torch.arange(6), indexing="ij")
    same = group[i] == other_group[j]
    got = g.overlapped_above(boxes_t, others, 0.5, shape, pairs=(i[same], j[same]))
    expected = torch.zeros(len(boxes), dtype=torch.bool)
    for k in (0, 1):  # each image asked on its own
        expected[group == k] = g.shape_iou_matrix(boxes_t[group == k], others[other_group == k], shape).max(1).values > 0.5
    assert torch.equal(got, expected) and not torch.equal(got, g.overlapped_above(boxes_t, others, 0.5, shape))
    assert not g.overlapped_above(boxes_t, others[:0], 0.5, shape).any()
    assert g.overlapped_above(boxes_t[:0], others, 0.5, shape).shape == (0,)


def test_rotated_nms_edge_cases():
    empty = g.rotated_nms(torch.zeros((0, 5)), torch.zeros(0), 0.5)
    assert empty.dtype == torch.long and empty.numel() == 0
    box = torch.tensor([[50.0, 50.0, 20.0, 10.0, 0.0]])
    # Duplicates: the first of equal scores survives; a disjoint box survives too.
    boxes = torch.cat([box, box, box + torch.tensor([100.0, 0, 0, 0, 0])])
    assert g.rotated_nms(boxes, torch.tensor([0.9, 0.9, 0.1]), 0.5).tolist() == [0, 2]
    assert g.rotated_nms(boxes, torch.tensor([0.1, 0.9, 0.5]), 0.5).tolist() == [1, 2]
    with pytest.raises(ValueError):
        g.rotated_nms(boxes, torch.tensor([0.1, 0.9, 0.5]), 0.5, shape="triangle")
    with pytest.raises(ValueError):
        g.rotated_nms(boxes, torch.tensor([0.1, 0.9]), 0.5)


def test_shape_iou_matrix_takes_each_shapes_own_iou():
    a = np.array([[50.0, 50.0, 40.0, 20.0, 10.0]])
    b = np.array([[58.0, 54.0, 36.0, 24.0, -20.0], [200.0, 50.0, 40.0, 20.0, 0.0]])
    for shape, numpy_iou in (("rectangle", g.rbox_iou), ("ellipse", g.ellipse_iou)):  # the float64 one-pair kernels
        got = g.shape_iou_matrix(a, b, shape).numpy()
        np.testing.assert_allclose(got, [[numpy_iou(a[0], b[0]), 0.0]], atol=1e-6)
    assert abs(g.rbox_iou(a[0], b[0]) - g.ellipse_iou(a[0], b[0])) > 0.02  # the pair tells the shapes apart
    with pytest.raises(ValueError):
        g.shape_iou_matrix(a, b, "triangle")


def test_convex_overlap_is_a_positive_polygon_iou_without_clipping():
    rng = np.random.default_rng(3)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert not g.convex_overlap(square, square + [1.0, 0.0])  # sharing an edge is no overlap
    assert not g.convex_overlap(square, square + [1.0, 1.0])  # nor is sharing a corner
    assert g.convex_overlap(square, square[::-1] + [0.999, 0.5])  # either orientation
    hexagon = np.stack([np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)], 1) * 0.6
    answers = []
    for _ in range(400):  # a rotated hexagon swept past a rotated rectangle, far off the origin: near-touches too
        a = rng.uniform(-np.pi, np.pi)
        rect = g.rbox_to_polygon([500.0, 300.0, 2.0, 0.7, np.degrees(a)])
        d = rng.uniform(-np.pi, np.pi)
        for r in np.linspace(0.0, 2.5, 40):
            q = hexagon + [500.0 + r * np.cos(d), 300.0 + r * np.sin(d)]
            answers.append(g.convex_overlap(q, rect))
            assert answers[-1] == (g.polygon_iou(q, rect) > 0), (a, d, r)
    assert 0.3 < np.mean(answers) < 0.7


def test_probiou_pairwise_is_the_matrix_diagonal_and_keeps_the_angle_symmetries():
    a = torch.tensor([[10.0, 10, 20, 10, 30], [0, 0, 8, 8, 0], [5, 5, 30, 6, -80], [0, 0, 10, 10, 0]],
                     dtype=torch.float64, requires_grad=True)
    b = torch.tensor([[11.0, 10, 18, 10, 25], [0, 1, 8, 8, 45], [5, 5, 30, 6, 100], [40, 0, 10, 10, 0]],
                     dtype=torch.float64)
    pairwise = g.probiou_pairwise(a, b)
    assert torch.allclose(pairwise, torch.diagonal(g.probiou_matrix(a, b)))
    assert pairwise[2] > 0.999  # the same box turned by 180 deg
    assert torch.allclose(g.probiou_pairwise(a[1:2], b[1:2].clone().index_fill_(1, torch.tensor([1]), 0.0)),
                          torch.ones(1, dtype=torch.float64), atol=1e-3)  # a square turned by 45 deg: the same Gaussian
    assert 0 < pairwise[0] < 1 and pairwise[3] < 1e-3  # overlapping, and far apart
    (1 - pairwise[0]).backward()
    assert a.grad[0, 0] < 0 and a.grad[0, 2] > 0  # further right and narrower is nearer b[0]
    with pytest.raises(ValueError):
        g.probiou_pairwise(a[:2], b[:3])
