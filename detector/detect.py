"""Inference: ``detector.load(W).detect(image)`` -> detections with shape, rbox and score; drawing as the
paper's Fig. 1 (pink ellipses, yellow rectangles, green confidence).

``W`` is a checkpoint written by :func:`detector.train.train` (weights, config, anchors and class names)
or the word ``classical`` for the OpenCV baseline, which answers the same ``detect`` call.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from detector.data import fitted_canvas, letterbox_matrix, prepare, warp
from detector.model import ModelConfig, RotatedDetector, decode
from synthgen import atomic
from synthgen.errors import UserError, output_folder, warn
from synthgen.geometry import normalize_rbox, rotated_nms, transform_rbox
from synthgen.pictures import IMAGE_SUFFIXES, SHAPE_COLOURS_BGR, PictureError, image_files, read_picture, write_png

GREEN = (0, 255, 0)  # BGR, the score text


@dataclass(frozen=True)
class Detection:
    """One detected face: ``shape`` "ellipse" | "rectangle", ``rbox`` (5,) in image px (geometry
    convention: w >= h, angle in [-90, 90) deg; for an ellipse the full axes), ``score`` in [0, 1]."""

    shape: str
    rbox: np.ndarray
    score: float


def resolve_device(device: str = "auto") -> torch.device:
    """``auto`` -> CUDA when present, else CPU; otherwise the named device (checked)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"--device {device}: no CUDA GPU is visible here; use --device cpu or auto")
    try:
        return torch.device(device)
    except RuntimeError as exc:
        raise UserError(f"--device {device!r} is not a torch device; use auto, cpu or cuda") from exc


def half_precision(device: torch.device) -> torch.dtype | None:
    """The autocast type a device computes fast: fp16 on CUDA, bf16 on a CPU with native bf16 arithmetic
    (AVX512-BF16 or AMX; ``python -m bench train`` rates it against fp32); None where half precision would be
    emulated and slower."""
    if device.type == "cuda":
        return torch.float16
    if device.type == "cpu" and (torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()):
        return torch.bfloat16
    return None


@contextmanager
def torch_threads(n: int):
    """Run the block with ``n`` torch threads (and onnxruntime sessions loaded in it), then restore the count.

    Why: a detector called one frame at a time between other work (the grasp cell's physics and
    rendering) gains little from a second thread, and on a machine whose cores are shared OpenMP's
    waiting threads made a frame about ten times slower (measured once, see :mod:`detector.video`).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def postprocess(raw: torch.Tensor, anchors: torch.Tensor, cell_margin: float, class_names, conf: float, iou: float,
                pre_nms: int = 1000, max_det: int = 100) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Raw head output (B, H, W, A, 6 + C) -> per image (rboxes (K,5) canvas px, scores (K,), classes (K,)).

    Score = confidence x best class probability; the ``pre_nms`` best above ``conf`` go to rotated NMS,
    per class (rectangle IoU for rectangles, ellipse IoU for ellipses); the ``max_det`` best survive.
    """
    rboxes, obj, cls_p = decode(raw.float(), anchors, cell_margin=cell_margin)
    best_p, best_c = cls_p.max(dim=-1)
    scores = obj * best_p
    out = []
    for b in range(raw.shape[0]):
        s, c, r = scores[b].reshape(-1), best_c[b].reshape(-1), rboxes[b].reshape(-1, 5)
        keep = torch.nonzero(s >= conf).squeeze(1)
        keep = keep[s[keep].argsort(descending=True)[:pre_nms]]
        s, c, r = s[keep].cpu(), c[keep].cpu(), r[keep].cpu()
        kept = nms_per_class(r, s, c, class_names, iou, max_det)
        out.append((r[kept].double().numpy(), s[kept].double().numpy(), c[kept].numpy()))
    return out


def nms_per_class(rboxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, class_names, iou: float,
                  max_det: int, nms=rotated_nms) -> torch.Tensor:
    """Indices of the boxes that ``nms(rboxes, scores, iou, shape=NAME)`` keeps within each class (by
    default greedy rotated NMS: rectangle IoU for rectangles, ellipse IoU for ellipses), best first, at most
    ``max_det``; ``classes`` index ``class_names``."""
    kept = []
    for k, name in enumerate(class_names):
        idx = torch.nonzero(classes == k).squeeze(1)
        if len(idx):
            kept.append(idx[nms(rboxes[idx].double(), scores[idx].double(), iou, shape=name)])
    kept = torch.cat(kept) if kept else torch.zeros(0, dtype=torch.long)
    return kept[scores[kept].argsort(descending=True)[:max_det]]


def rect_letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The image scaled as the square letterbox scales it (longer side to ``size``), on the smallest
    canvas of multiples of 32 that holds it; and the similarity (2x3) from image to canvas px.

    Why: a 640x480 frame fills only 416x312 of the 416x416 square; the network is fully convolutional,
    so the rectangular 416x320 canvas sees the objects at the trained scale with 23 % fewer pixels
    (``python -m bench video`` times the network on both).
    """
    h, w = image.shape[:2]
    canvas = fitted_canvas(w, h, size)
    A = letterbox_matrix(w, h, size, canvas)
    return warp(image, A, canvas), A


class Detector:
    """A trained network with its anchors, class names and input size; ``detect(image_bgr)``.

    ``rect``: letterbox onto the smallest rectangular canvas (:func:`rect_letterbox`) instead of the
    trained square -- the same scale, less padding; video uses it for speed.
    """

    def __init__(self, model: RotatedDetector, class_names, device: torch.device, conf: float = 0.25,
                 iou: float = 0.45, rect: bool = False):
        self.model = model.to(device).eval()
        self.class_names, self.device, self.conf, self.iou, self.rect = tuple(class_names), device, conf, iou, rect
        self.size = model.config.img
        self.name = model.config.preset

    @torch.inference_mode()
    def detect(self, image: np.ndarray, conf: float | None = None, iou: float | None = None) -> list[Detection]:
        """Detections in one BGR uint8 image (H, W, 3), best first."""
        if self.rect:
            canvas, A = rect_letterbox(image, self.size)
        else:
            canvas, _, A = prepare(image, np.zeros((0, 6)), self.size)
        x = torch.from_numpy(np.ascontiguousarray(canvas.transpose(2, 0, 1)))[None].to(self.device).float() / 255
        raw = self.model(x)
        (rboxes, scores, classes), = postprocess(raw, self.model.anchors, self.model.config.cell_margin,
                                                 self.class_names, self.conf if conf is None else conf,
                                                 self.iou if iou is None else iou)
        if not len(rboxes):
            return []
        A_inv = cv2.invertAffineTransform(A)
        rboxes = normalize_rbox(transform_rbox(rboxes, A_inv).reshape(-1, 5))
        return [Detection(self.class_names[int(c)], r, float(s)) for r, s, c in zip(rboxes, scores, classes)]


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> dict:
    """The checkpoint dict, or a UserError saying what is wrong with the file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"--weights {path}: no such file; train one with `synthgen train` or pass 'classical'")
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
        ckpt["config"], ckpt["anchors"], ckpt["model"], ckpt["class_names"]  # noqa: B018 - presence check
    except Exception as exc:  # a truncated file, or not a detector checkpoint
        reason = (str(exc).strip().splitlines() or [""])[0][:120]
        raise UserError(f"--weights {path} is not a detector checkpoint ({type(exc).__name__}: {reason}): pass a .pt "
                        "that 'synthgen train' wrote (best.pt or last.pt), or 'classical'") from None
    return ckpt


def load(weights: str | Path, device: str = "auto", conf: float = 0.25, iou: float = 0.45, onnx: bool = True,
         rect: bool | None = None):
    """A ready detector: a checkpoint path, ``"classical"`` for the OpenCV baseline, or
    ``"ultralytics:PATH"`` for a YOLO-OBB peer (:mod:`detector.ultralytics_peer`). On the CPU a
    checkpoint's up-to-date ONNX export runs instead of torch, being faster (:mod:`detector.onnx_model`),
    unless ``onnx`` is False. ``rect``: see :class:`Detector`; by default the canvas the checkpoint was
    trained on (``synthgen train --rect``); the baseline works on the image itself."""
    if str(weights) == "classical":
        from detector.classical import ClassicalDetector

        if device not in ("auto", "cpu"):
            warn(f"--device {device} is not used: the classical detector runs on the CPU")
        return ClassicalDetector(iou=iou)
    if str(weights).startswith("ultralytics:"):  # the peer benchmark's model (detector.ultralytics_peer)
        from detector.ultralytics_peer import PREFIX, load_peer

        if device not in ("auto", "cpu"):
            warn(f"--device {device} is not used: an Ultralytics peer runs on the CPU")
        return load_peer(Path(str(weights)[len(PREFIX):]), conf, iou)
    dev = resolve_device(device)
    ckpt = load_checkpoint(weights, dev)
    config = ModelConfig.from_json(ckpt["config"])
    anchors = torch.as_tensor(ckpt["anchors"])
    if rect is None:
        rect = bool(ckpt.get("args", {}).get("rect", False))
    if onnx and dev.type == "cpu":
        from detector.onnx_model import onnx_network

        network = onnx_network(Path(weights), config, anchors, any_size=rect)
        if network is not None:
            return Detector(network, ckpt["class_names"], dev, conf, iou, rect)
    model = RotatedDetector(config, anchors)
    model.load_state_dict(ckpt["model"])
    return Detector(model, ckpt["class_names"], dev, conf, iou, rect)


def draw(image: np.ndarray, detections: list[Detection], thickness: int = 2) -> np.ndarray:
    """A copy of ``image`` with ellipses in pink, rectangles in yellow and each score in green."""
    out = image.copy()
    for det in detections:
        cx, cy, w, h, angle = (float(v) for v in det.rbox)
        if det.shape == "ellipse":
            cv2.ellipse(out, ((cx, cy), (w, h), angle), SHAPE_COLOURS_BGR["ellipse"], thickness, cv2.LINE_AA)
        else:
            box = cv2.boxPoints(((cx, cy), (w, h), angle))
            cv2.polylines(out, [np.round(box).astype(np.int32)], True, SHAPE_COLOURS_BGR["rectangle"], thickness,
                          cv2.LINE_AA)
        cv2.putText(out, f"{det.score:.2f}", (int(cx) - 14, int(cy) + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, GREEN, 1,
                    cv2.LINE_AA)
    return out


def image_paths(source: str | Path) -> list[Path]:
    """An image file, or the images of a folder (sorted)."""
    source = Path(source)
    if source.is_dir():
        paths = image_files(source)
        if not paths:
            raise UserError(f"{source} holds no images ({', '.join(IMAGE_SUFFIXES)}): pass an image or a folder of them")
        return paths
    if not source.is_file():
        raise UserError(f"{source}: no such image or folder; pass an image, a folder of images, a video file or "
                        "a camera index")
    return [source]


def detect(source: str | Path, weights: str | Path, out: str | Path = "runs/detect", conf: float = 0.25,
           device: str = "auto") -> list[Path]:
    """Detect in an image or every image of a folder; write each drawn as ``OUT/<name>.png``.

    In a folder, an image that cannot be read is skipped with one warning at the end (the others are drawn).
    """
    from synthgen.progress import progress

    if not 0.0 <= conf <= 1.0:
        raise UserError(f"--conf {conf:g} is a score threshold and must lie in [0, 1], e.g. 0.25")
    out = output_folder(out)
    paths = image_paths(source)
    det = load(weights, device, conf=conf)
    skipped = []
    with atomic.all_or_nothing(out) as written:
        for path in progress(paths, total=len(paths), desc="detect", unit="img"):
            try:
                image = read_picture(path)
            except PictureError as exc:
                if len(paths) == 1:
                    raise UserError(f"cannot read image {path}: {exc}; pass a JPEG or PNG image") from None
                skipped.append(f"{path.name} ({exc})")
                continue
            dest = out / f"{path.stem}.png"
            write_png(dest, draw(image, det.detect(image)))
            written.append(dest)
        if not written:
            raise UserError(f"none of the {len(paths)} images in {source} can be read (first: {skipped[0]})")
    if skipped:
        warn(f"skipped {len(skipped)} unreadable images in {source} (first: {skipped[0]}); drew the other "
             f"{len(written)}")
    return written
