"""The classical baseline: OpenCV edges and contours, ``fitEllipse`` / ``minAreaRect`` and shape tests.

For every closed contour of the (slightly dilated) Canny edge map, fit both an ellipse
(``cv2.fitEllipse``) and a rotated rectangle (``cv2.minAreaRect``), rasterise the filled contour and
each fit in the contour's bounding window, and keep the better fit if its pixel IoU with the contour
passes ``min_fit``; that IoU is the detection's score. Contours smaller than ``min_area_frac`` of the
image are noise. Duplicates (a contour traced on both sides of an edge) are removed with the same
rotated NMS as the network's. It answers ``detect(image)`` like :class:`detector.detect.Detector`, so
``synthgen eval --weights classical`` scores it with exactly the same code.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from detector.detect import Detection
from synthgen.geometry import normalize_rbox, rotated_nms


#: An ellipse fit whose longer axis is more than this many times the contour's bounding-box diagonal (plus
#: a few px) cannot reach ``min_fit``: a window that wide holds at most 0.61 of such an ellipse's area, which
#: bounds its pixel IoU with the contour. It scores 0 without being drawn. The algebraic fit of a nearly
#: straight edge band is a sliver of a huge ellipse: one test image of ``make train`` asked for a 257,898 x
#: 258,260 px window (62 GiB). A rectangle fit never leaves the contour's reach.
MAX_FIT_REACH = 2.0


def _filled(shape_hw, offset, draw) -> np.ndarray:
    mask = np.zeros(shape_hw, np.uint8)
    draw(mask, offset)
    return mask > 0


def _mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


class ClassicalDetector:
    """Edge/contour ellipse and rectangle finder with the :class:`~detector.detect.Detector` interface."""

    name = "classical"

    def __init__(self, min_area_frac: float = 0.0015, min_fit: float = 0.85, iou: float = 0.45,
                 blur: int = 5, dilate: int = 3):
        self.min_area_frac, self.min_fit, self.iou, self.blur, self.dilate = min_area_frac, min_fit, iou, blur, dilate

    def detect(self, image: np.ndarray, conf: float | None = None, iou: float | None = None) -> list[Detection]:
        """Detections in a BGR uint8 image, best first (``conf``: minimum score, default ``min_fit``)."""
        gray = cv2.GaussianBlur(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), (self.blur, self.blur), 0)
        median = float(np.median(gray))
        edges = cv2.Canny(gray, int(max(0, 0.66 * median)), int(min(255, 1.33 * median)))
        edges = cv2.dilate(edges, np.ones((self.dilate, self.dilate), np.uint8))
        contours, _ = cv2.findContours(edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        min_area = self.min_area_frac * image.shape[0] * image.shape[1]
        found = {"ellipse": [], "rectangle": []}
        for contour in contours:
            if len(contour) < 5 or cv2.contourArea(contour) < min_area:
                continue
            shape, rbox, score = self._classify(contour)
            if score >= (self.min_fit if conf is None else max(conf, self.min_fit)):
                found[shape].append((rbox, score))
        detections = []
        for shape, items in found.items():
            if not items:
                continue
            rboxes = torch.tensor(np.array([r for r, _ in items]))
            scores = torch.tensor([s for _, s in items], dtype=torch.float64)
            for k in rotated_nms(rboxes, scores, self.iou if iou is None else iou, shape=shape).tolist():
                detections.append(Detection(shape, normalize_rbox(items[k][0]), items[k][1]))
        return sorted(detections, key=lambda d: -d.score)

    def _classify(self, contour: np.ndarray) -> tuple[str, np.ndarray, float]:
        """The better of the ellipse and rectangle fits: (shape, rbox, pixel IoU with the contour)."""
        (ex, ey), (ew, eh), ea = cv2.fitEllipse(contour)
        (rx, ry), (rw, rh), ra = cv2.minAreaRect(contour)
        x, y, w, h = cv2.boundingRect(contour)
        ellipse_in_reach = max(ew, eh) <= MAX_FIT_REACH * np.hypot(w, h) + 4  # False for NaN axes too
        pad = int(max(rw, rh, *((ew, eh) if ellipse_in_reach else ()))) // 2 + 2
        window = (h + 2 * pad, w + 2 * pad)
        off = np.array([x - pad, y - pad], np.float64)
        region = _filled(window, off, lambda m, o: cv2.drawContours(m, [contour - o.astype(np.int32)], -1, 1, -1))
        rect = _filled(window, off, lambda m, o: cv2.fillPoly(
            m, [np.round(cv2.boxPoints(((rx - o[0], ry - o[1]), (rw, rh), ra))).astype(np.int32)], 1))
        iou_e, iou_r = 0.0, _mask_iou(region, rect)
        if ellipse_in_reach:
            iou_e = _mask_iou(region, _filled(window, off, lambda m, o: cv2.ellipse(
                m, ((ex - o[0], ey - o[1]), (ew, eh), ea), 1, -1)))
        if iou_e >= iou_r:
            return "ellipse", np.array([ex, ey, ew, eh, ea], np.float64), iou_e
        return "rectangle", np.array([rx, ry, rw, rh, ra], np.float64), iou_r
