"""``--weights ultralytics:PATH``: an Ultralytics YOLO-OBB model answering ``detect`` as synthgen's own
detector does, so that ``synthgen eval`` scores it with the same code (``make bench-peer``).

Ultralytics (AGPL-3.0) is a benchmark tool here, never a dependency: it is imported only for such
weights, in the peer's own virtual environment (``.peer-venv``, :mod:`bench.peer`), since its
torchvision does not import beside the project's torch. Its boxes are ``x y w h r`` in pixel edges
with ``r`` in radians turning +x toward +y; synthgen's rboxes are in pixel centres and degrees
(:mod:`synthgen.geometry`). An ellipse's box is its bounding rectangle, as in the YOLO-OBB export.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from detector.detect import Detection
from detector.model import CLASS_NAMES
from synthgen.errors import UserError
from synthgen.geometry import normalize_rbox

PREFIX = "ultralytics:"


def from_xywhr(xywhr: np.ndarray) -> np.ndarray:
    """Ultralytics' OBB boxes ``(N, 5)`` (pixel edges, radians) as synthgen rboxes (pixel centres, degrees)."""
    xywhr = np.asarray(xywhr, dtype=np.float64).reshape(-1, 5)
    return normalize_rbox(np.column_stack([xywhr[:, :2] - 0.5, xywhr[:, 2:4], np.degrees(xywhr[:, 4])]))


class UltralyticsDetector:
    """``detect(image_bgr)`` of an Ultralytics OBB checkpoint trained on a ``synthgen export --format
    yolo-obb`` dataset (class names ``ellipse`` and ``rectangle``), on the CPU at ``size``."""

    def __init__(self, path: Path, conf: float = 0.25, iou: float = 0.45, size: int = 416):
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise UserError(f"--weights {PREFIX}{path} needs Ultralytics, which lives in the peer's virtual "
                            "environment (.peer-venv, made by make bench-peer; it lacks the libraries of synthgen's "
                            "other commands): run eval there as bench/peer.py does, PYTHONPATH=. .peer-venv/bin/python "
                            "-c 'from detector.cli import eval_; eval_()' --weights ... --data ...") from exc
        if not Path(path).is_file():
            raise UserError(f"--weights {PREFIX}{path}: no such file")
        self.model = YOLO(str(path), task="obb")
        unknown = set(self.model.names.values()) - set(CLASS_NAMES)
        if unknown:
            raise UserError(f"--weights {PREFIX}{path}: classes {sorted(unknown)} are not {', '.join(CLASS_NAMES)}")
        self.conf, self.iou, self.size, self.name = conf, iou, size, "yolov8n-obb"

    def detect(self, image: np.ndarray, conf: float | None = None, iou: float | None = None) -> list[Detection]:
        """Detections in one BGR uint8 image, best first."""
        (result,) = self.model.predict(image, imgsz=self.size, conf=self.conf if conf is None else conf,
                                       iou=self.iou if iou is None else iou, device="cpu", verbose=False)
        obb = result.obb
        xywhr, scores, classes = (t.cpu().numpy().astype(np.float64) for t in (obb.xywhr, obb.conf, obb.cls))
        rboxes = from_xywhr(xywhr)
        return [Detection(self.model.names[int(classes[k])], rboxes[k], float(scores[k])) for k in np.argsort(-scores)]
