"""``--weights ultralytics:PATH``: an Ultralytics YOLO-OBB model answering ``detect`` as synthgen's own
detector does, so that ``synthgen eval`` scores it with the same code (``make bench-peer``).

Ultralytics (AGPL-3.0) is a benchmark tool here, never a dependency. ``PATH.onnx`` -- the peer exported by
Ultralytics' own exporter (``bench/peer_export.py``, run in the peer's ``.peer-venv``) -- runs here, in the
project's environment, on onnxruntime: :class:`OnnxPeerDetector` repeats what ``YOLO(pt).predict`` does around
the network (its letterbox, its decoding, its NMS: Fast NMS on the probabilistic IoU, written in
:mod:`synthgen.geometry`), so that its boxes are predict's (on a held-out demo split of 300 images at eval's
conf 0.01: the same 14,122 boxes, the same mAP to 1e-9; on 20 of them every box's IoU with its twin above
0.9999 and scores equal to 2e-5; ``tests/test_ultralytics_peer.py`` checks it where the peer's environment
is). ``PATH.pt`` needs Ultralytics itself (:class:`UltralyticsDetector`), which imports only in the peer's
environment, since its torchvision does not import beside the project's torch. Ultralytics' boxes are
``x y w h r`` in pixel edges with ``r`` in radians turning +x toward +y; synthgen's rboxes are in pixel centres and
degrees (:mod:`synthgen.geometry`). An ellipse's box is its bounding rectangle, as in the YOLO-OBB export.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import cv2
import numpy as np
import torch

from detector.detect import Detection, nms_per_class
from detector.model import CLASS_NAMES
from synthgen.errors import UserError
from synthgen.geometry import fast_nms, normalize_rbox

PREFIX = "ultralytics:"
PAD_VALUE = 114  # Ultralytics' letterbox grey
MAX_DET = 300  # Ultralytics' predict default: the most detections kept per image
EXPORT_HOW = "bench/peer_export.py in the peer's environment (.peer-venv/bin/python bench/peer_export.py PATH.pt)"


def from_xywhr(xywhr: np.ndarray) -> np.ndarray:
    """Ultralytics' OBB boxes ``(N, 5)`` (pixel edges, radians) as synthgen rboxes (pixel centres, degrees)."""
    xywhr = np.asarray(xywhr, dtype=np.float64).reshape(-1, 5)
    return normalize_rbox(np.column_stack([xywhr[:, :2] - 0.5, xywhr[:, 2:4], np.degrees(xywhr[:, 4])]))


def load_peer(path: Path, conf: float = 0.25, iou: float = 0.45):
    """The detector of ``--weights ultralytics:PATH``: an ONNX export here, a checkpoint where Ultralytics imports."""
    if not Path(path).is_file():
        raise UserError(f"--weights {PREFIX}{path}: no such file; pass the peer's ONNX export (make bench-peer "
                        f"writes runs/bench/peer/weights/best.onnx) or make one with {EXPORT_HOW}")
    if Path(path).suffix.lower() == ".onnx":
        return OnnxPeerDetector(Path(path), conf, iou)
    return UltralyticsDetector(Path(path), conf, iou)


def letterbox(image: np.ndarray, shape: tuple[int, int], auto: bool, stride: int):
    """Ultralytics' predict letterbox (``LetterBox``): the image scaled to fit ``shape`` (rows, cols),
    centred on grey; ``auto`` pads only to the next multiple of ``stride`` (its minimal rectangle, for an
    export of any size). Returns the canvas, the gains (x, y) and the padding (left, top) in px."""
    h, w = image.shape[:2]
    r = min(shape[0] / h, shape[1] / w)
    new_w, new_h = max(round(w * r), 1), max(round(h * r), 1)
    dw, dh = shape[1] - new_w, shape[0] - new_h
    if auto:
        dw, dh = dw % stride, dh % stride
    left, right, top, bottom = round(dw / 2 - 0.1), round(dw / 2 + 0.1), round(dh / 2 - 0.1), round(dh / 2 + 0.1)
    if (w, h) != (new_w, new_h):
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    canvas = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(PAD_VALUE,) * 3)
    return canvas, (new_w / w, new_h / h), (left, top)


def _fast_nms(rboxes, scores, iou, shape):
    """Ultralytics' OBB NMS, the same for either shape: Fast NMS on the probabilistic IoU, on the canvas."""
    return fast_nms(rboxes, scores, iou)


class OnnxPeerDetector:
    """``detect(image_bgr)`` of an Ultralytics YOLO-OBB export (``format="onnx"``, without its NMS), on
    onnxruntime. Its output ``(1, 4 + C + 1, N)`` holds per anchor ``cx cy w h`` in canvas px (edges), the
    C class scores and the angle in radians; a box's score is its best class's, kept above ``conf``."""

    def __init__(self, path: Path, conf: float = 0.25, iou: float = 0.45):
        from detector.onnx_model import cpu_session

        try:
            self.session = cpu_session(path)
        except ImportError as exc:
            raise UserError(f"--weights {PREFIX}{path} needs onnxruntime: pip install -e '.[onnx]'") from exc
        except Exception as exc:  # not an ONNX file, or a truncated one
            reason = (str(exc).strip().splitlines() or [""])[0][:120]
            raise UserError(f"--weights {PREFIX}{path} is not an ONNX model ({reason}): export the peer with "
                            f"{EXPORT_HOW}") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("task") != "obb" or meta.get("end2end", "False") != "False" or "names" not in meta:
            raise UserError(f"--weights {PREFIX}{path} is not an Ultralytics OBB export without NMS (its metadata "
                            f"says task {meta.get('task')!r}, end2end {meta.get('end2end')!r}): export an OBB "
                            f"checkpoint with {EXPORT_HOW}")
        names = ast.literal_eval(meta["names"])
        self.class_names = tuple(names[k] for k in sorted(names))
        unknown = set(self.class_names) - set(CLASS_NAMES)
        if unknown:
            raise UserError(f"--weights {PREFIX}{path}: classes {sorted(unknown)} are not {', '.join(CLASS_NAMES)}; "
                            "train the peer on a `synthgen export --format yolo-obb` dataset")
        rows, cols = self.session.get_inputs()[0].shape[2:]
        self.auto = not (isinstance(rows, int) and isinstance(cols, int))  # dynamic: the minimal rectangle
        self.shape = tuple(ast.literal_eval(meta["imgsz"])) if self.auto else (rows, cols)
        self.stride = int(meta.get("stride", 32))
        self.path, self.conf, self.iou, self.size = path, conf, iou, max(self.shape)
        found = re.match(r"Ultralytics (\S+) model", meta.get("description", ""))
        self.name = found.group(1).lower() if found else "ultralytics-obb"

    def detect(self, image: np.ndarray, conf: float | None = None, iou: float | None = None) -> list[Detection]:
        """Detections in one BGR uint8 image, best first."""
        canvas, (gx, gy), (left, top) = letterbox(image, self.shape, self.auto, self.stride)
        x = np.ascontiguousarray(canvas[..., ::-1].transpose(2, 0, 1))[None].astype(np.float32) / 255  # RGB NCHW
        (out,) = self.session.run(None, {self.session.get_inputs()[0].name: x})
        pred = out[0].T.astype(np.float64)  # (N, 4 + C + 1)
        nc = len(self.class_names)
        if pred.shape[1] != 5 + nc:
            raise UserError(f"--weights {PREFIX}{self.path}: its output has {pred.shape[1]} rows per anchor, not "
                            f"5 + {nc} classes (an OBB head's x y w h, scores, angle): export it with {EXPORT_HOW}")
        scores, classes = pred[:, 4:4 + nc].max(axis=1), pred[:, 4:4 + nc].argmax(axis=1)
        keep = scores > (self.conf if conf is None else conf)
        xywhr, scores, classes = pred[keep][:, [0, 1, 2, 3, 4 + nc]], scores[keep], classes[keep]
        kept = nms_per_class(torch.from_numpy(from_xywhr(xywhr)), torch.from_numpy(scores), torch.from_numpy(classes),
                             self.class_names, self.iou if iou is None else iou, MAX_DET, nms=_fast_nms).numpy()
        xywhr = (xywhr[kept] - [left, top, 0, 0, 0]) / [gx, gy, gx, gy, 1]  # canvas to image px (edges)
        rboxes = from_xywhr(xywhr)
        return [Detection(self.class_names[classes[k]], rbox, float(scores[k])) for k, rbox in zip(kept, rboxes)]


class UltralyticsDetector:
    """``detect(image_bgr)`` of an Ultralytics OBB checkpoint trained on a ``synthgen export --format
    yolo-obb`` dataset (class names ``ellipse`` and ``rectangle``), on the CPU at ``size`` (default: the
    size it was trained at), by Ultralytics' own ``predict`` (its NMS included)."""

    def __init__(self, path: Path, conf: float = 0.25, iou: float = 0.45, size: int | None = None):
        try:
            from ultralytics import YOLO
        except Exception as exc:  # not installed, or its torchvision clashing with this torch
            raise UserError(f"--weights {PREFIX}{path} needs Ultralytics, which does not import here "
                            f"({type(exc).__name__}): export the checkpoint to ONNX in the peer's environment, "
                            f"`.peer-venv/bin/python bench/peer_export.py {path}`, then pass "
                            f"--weights {PREFIX}{Path(path).with_suffix('.onnx')}") from None
        self.model = YOLO(str(path), task="obb")
        unknown = set(self.model.names.values()) - set(CLASS_NAMES)
        if unknown:
            raise UserError(f"--weights {PREFIX}{path}: classes {sorted(unknown)} are not {', '.join(CLASS_NAMES)}")
        size = size or self.model.overrides.get("imgsz", 640)  # a checkpoint keeps its training imgsz
        self.conf, self.iou, self.size, self.name = conf, iou, size, "yolov8n-obb"

    def detect(self, image: np.ndarray, conf: float | None = None, iou: float | None = None) -> list[Detection]:
        """Detections in one BGR uint8 image, best first."""
        (result,) = self.model.predict(image, imgsz=self.size, conf=self.conf if conf is None else conf,
                                       iou=self.iou if iou is None else iou, device="cpu", verbose=False)
        obb = result.obb
        xywhr, scores, classes = (t.cpu().numpy().astype(np.float64) for t in (obb.xywhr, obb.conf, obb.cls))
        rboxes = from_xywhr(xywhr)
        return [Detection(self.model.names[int(classes[k])], rboxes[k], float(scores[k])) for k in np.argsort(-scores)]
