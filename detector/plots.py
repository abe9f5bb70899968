"""Line charts drawn with OpenCV (no plotting library needed): PR curves and training curves."""

from __future__ import annotations

import math

import cv2
import numpy as np

BG, AXIS, GRID = (255, 255, 255), (40, 40, 40), (225, 225, 225)
PALETTE = [(180, 105, 255), (0, 190, 230), (200, 120, 0), (60, 160, 60), (0, 0, 200), (120, 60, 160)]  # BGR


def _nice_range(lo: float, hi: float) -> tuple[float, float]:
    if not math.isfinite(lo) or not math.isfinite(hi):
        return 0.0, 1.0
    if hi - lo < 1e-12:
        return lo - 0.5, hi + 0.5
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def line_chart(series: dict[str, tuple], title: str, xlabel: str, ylabel: str, size=(640, 420),
               xlim: tuple[float, float] | None = None, ylim: tuple[float, float] | None = None) -> np.ndarray:
    """A BGR image of one chart: ``series`` maps a legend label to (xs, ys)."""
    w, h = size
    left, right, top, bottom = 70, 20, 40, 50
    img = np.full((h, w, 3), BG, np.uint8)
    xs_all = np.concatenate([np.asarray(x, float) for x, _ in series.values()] or [np.zeros(1)])
    ys_all = np.concatenate([np.asarray(y, float) for _, y in series.values()] or [np.zeros(1)])
    finite = np.isfinite(ys_all)
    x0, x1 = xlim or _nice_range(float(xs_all.min()) if len(xs_all) else 0, float(xs_all.max()) if len(xs_all) else 1)
    y0, y1 = ylim or _nice_range(float(ys_all[finite].min()) if finite.any() else 0.0,
                                 float(ys_all[finite].max()) if finite.any() else 1.0)

    def px(x, y):
        return (int(round(left + (x - x0) / (x1 - x0) * (w - left - right))),
                int(round(h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom))))

    font = cv2.FONT_HERSHEY_SIMPLEX
    for i in range(6):
        fx, fy = x0 + (x1 - x0) * i / 5, y0 + (y1 - y0) * i / 5
        cv2.line(img, px(fx, y0), px(fx, y1), GRID, 1)
        cv2.line(img, px(x0, fy), px(x1, fy), GRID, 1)
        cv2.putText(img, f"{fx:.3g}", (px(fx, y0)[0] - 12, h - bottom + 18), font, 0.4, AXIS, 1, cv2.LINE_AA)
        cv2.putText(img, f"{fy:.3g}", (8, px(x0, fy)[1] + 4), font, 0.4, AXIS, 1, cv2.LINE_AA)
    cv2.rectangle(img, px(x0, y1), px(x1, y0), AXIS, 1)
    cv2.putText(img, title, (left, 25), font, 0.6, AXIS, 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 30, h - 12), font, 0.5, AXIS, 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (8, top - 10), font, 0.45, AXIS, 1, cv2.LINE_AA)
    for k, (label, (xs, ys)) in enumerate(series.items()):
        colour = PALETTE[k % len(PALETTE)]
        pts = [px(x, y) for x, y in zip(xs, ys) if math.isfinite(y)]
        if len(pts) == 1:
            cv2.circle(img, pts[0], 3, colour, -1)
        elif pts:
            cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)
        ly = top + 18 + 18 * k
        cv2.line(img, (w - right - 190, ly - 4), (w - right - 165, ly - 4), colour, 2)
        cv2.putText(img, label, (w - right - 160, ly), font, 0.45, AXIS, 1, cv2.LINE_AA)
    return img


