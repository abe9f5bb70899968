"""Rotated NMS and IoU throughput (synthgen.geometry), each against a simpler method in the same run."""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
import torch

from bench import Row
from synthgen import geometry as g

IMAGE_W, IMAGE_H = 640, 480


def detector_candidates(rng, n=2000, objects=40):
    """What a detector hands to NMS: jittered proposals around a few dozen objects, random scores."""
    obj = np.stack(
        [
            rng.uniform(20, IMAGE_W - 20, objects),
            rng.uniform(20, IMAGE_H - 20, objects),
            rng.uniform(20, 90, objects),
            rng.uniform(10, 60, objects),
            rng.uniform(-90, 90, objects),
        ],
        1,
    )
    boxes = obj[rng.integers(0, objects, n)]
    boxes[:, :2] += rng.normal(0, 0.08, (n, 2)) * boxes[:, 2:3]
    boxes[:, 2:4] *= np.exp(rng.normal(0, 0.1, (n, 2)))
    boxes[:, 4] += rng.normal(0, 5, n)
    return torch.tensor(boxes, dtype=torch.float32), torch.tensor(rng.uniform(0, 1, n), dtype=torch.float32)


def uniform_boxes(rng, n):
    w = rng.uniform(10, 80, n)
    h = w * rng.uniform(0.3, 1, n)
    boxes = np.stack([rng.uniform(0, IMAGE_W, n), rng.uniform(0, IMAGE_H, n), w, h, rng.uniform(-90, 90, n)], 1)
    return torch.tensor(boxes, dtype=torch.float32)


def naive_nms(boxes, scores, threshold):
    """Greedy NMS as a plain Python loop over pairs (numpy polygon-clipping IoU)."""
    boxes = boxes.double().numpy()
    keep = []
    for i in np.argsort(-scores.numpy(), kind="stable"):
        if all(g.rbox_iou(boxes[i], boxes[k]) <= threshold for k in keep):
            keep.append(i)
    return keep


def median_ms(fn, repeats):
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def run() -> list[Row]:
    # One intra-op thread: these are many small tensor ops, and on a shared 2-core machine two
    # OpenMP threads spin against the other load (measured: 60x slower at load average 6).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _measure()
    finally:
        torch.set_num_threads(threads)


def _measure() -> list[Row]:
    rng = np.random.default_rng(0)
    load = os.getloadavg()[0]
    rows = [Row("1-min load average at start (2 cores, shared)", load, "", "wall-clock medians, 1 torch thread")]
    boxes, scores = detector_candidates(rng)

    for shape in ("rectangle", "ellipse"):
        kept = g.rotated_nms(boxes, scores, 0.5, shape)
        ms = median_ms(lambda: g.rotated_nms(boxes, scores, 0.5, shape), 7)
        per_box = median_ms(lambda: g.rotated_nms(boxes, scores, 0.5, shape, block=1), 3)
        rows.append(
            Row(f"rotated NMS, 2,000 candidates, {shape} ({len(kept)} kept)", ms, "ms",
                f"{per_box:.1f} ms one kept box per step (block=1); target < 20 ms")
        )

    t0 = time.perf_counter()
    naive = naive_nms(boxes, scores, 0.5)
    naive_ms = 1e3 * (time.perf_counter() - t0)
    same = naive == g.rotated_nms(boxes, scores, 0.5).tolist()
    rows.append(Row("naive Python-loop NMS, same 2,000 rectangles", naive_ms, "ms", f"same kept set: {same}"))

    spread = uniform_boxes(rng, 2000)
    spread_scores = torch.tensor(rng.uniform(0, 1, 2000), dtype=torch.float32)
    kept = g.rotated_nms(spread, spread_scores, 0.5)
    rows.append(
        Row(f"rotated NMS, 2,000 uniform random rectangles ({len(kept)} kept)",
            median_ms(lambda: g.rotated_nms(spread, spread_scores, 0.5), 5), "ms", "worst case: most boxes kept")
    )

    a, b = uniform_boxes(rng, 1000), uniform_boxes(rng, 1000)
    for name, fn in (("rbox_iou_matrix", g.rbox_iou_matrix), ("ellipse_iou_matrix", g.ellipse_iou_matrix)):
        ms = median_ms(lambda: fn(a, b), 3)
        rate = f"{1e9 / ms:.3g} pairs/s incl. bounding-box culling"
        rows.append(Row(f"{name} 1,000 x 1,000 (640x480 image)", ms, "ms", rate))

    pairs_a = uniform_boxes(rng, 20000)
    pairs_b = pairs_a + torch.tensor(rng.normal(0, 1, (20000, 5)) * [5, 5, 3, 3, 10], dtype=torch.float32)
    pairs_b[:, 2:4] = pairs_b[:, 2:4].abs() + 1
    shapely_rate = _shapely_pairs_per_s(pairs_a[:2000].double().numpy(), pairs_b[:2000].double().numpy())
    for name, fn in (("rbox_iou_pairwise", g.rbox_iou_pairwise), ("ellipse_iou_pairwise", g.ellipse_iou_pairwise)):
        ms = median_ms(lambda: fn(pairs_a, pairs_b), 3)
        shapely = f"shapely: {shapely_rate:.3g} rectangle pairs/s"
        rows.append(Row(f"{name}, overlapping pairs", 2e4 / ms * 1e3, "pairs/s", shapely))
    return rows


def _shapely_pairs_per_s(a, b):
    try:
        from shapely.geometry import Polygon
    except ImportError:  # a test-only dependency
        return float("nan")

    t0 = time.perf_counter()
    for x, y in zip(a, b):
        p, q = Polygon(g.rbox_to_polygon(x)), Polygon(g.rbox_to_polygon(y))
        p.intersection(q).area / p.union(q).area
    return len(a) / (time.perf_counter() - t0)
