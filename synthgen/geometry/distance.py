"""Distances from points to line segments, in any dimension: what the grasp planner keeps the arm's links
from (a link is a segment with a radius) and what the feed's person keeps the hand's way clear of."""

import numpy as np


def segment_distances(points, a, b):
    """Euclidean distance from each point ``points[i]`` (N, D) to the segment from ``a`` to ``b`` (D,)."""
    points, a, b = (np.asarray(x, dtype=np.float64) for x in (points, a, b))
    ab = b - a
    t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-24), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
