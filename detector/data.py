"""COCO-rotated datasets (the files of INTERFACES §4): reading, letterboxing, label-exact augmentation.

Every geometric change of an image is one pixel-space similarity ``A`` (2x3) applied to the image
with ``cv2.warpAffine`` and to its labels with :func:`synthgen.geometry.transform_rbox`, so the two can
never disagree: the letterbox (scale the longer side to ``size``, centre, pad grey), then for training
a random scale with a translation that keeps every label inside the canvas (labels are never cut),
and left-right flips. No up-down flips or quarter turns: images keep the table's up near their own
(:data:`synthgen.render.viewpoints.UPRIGHT_ROLL_DEG`), which tells a box's top from its sides. HSV jitter
changes colours only.
With ``mosaic`` (:func:`mosaic`) an item is four such images, each filling one quadrant about a random point.

The canvas is the ``size`` square, or the rectangle :func:`training_canvas` chooses when every image of a
training set has one shape: a 640x480 set letterboxed to 256 fills 256x192 of the 256x256 square, and
the network is fully convolutional, so the rectangle gives the same scale at 3/4 of the pixels, hence
of the time of a training step. Images stay in
OpenCV's BGR order throughout: the network is trained on what ``cv2.imread`` gives.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from detector.model import CLASS_NAMES
from synthgen.dataset.coco import is_ignored
from synthgen.errors import UserError
from synthgen.pictures import PictureError, read_picture
from synthgen.geometry import (affine_flip_lr, affine_points, affine_similarity, as_homogeneous, rbox_to_polygon,
                               transform_rbox)

PAD_VALUE = 114  # grey of the letterbox border and of everything augmentation uncovers


@dataclass(frozen=True)
class ImageRecord:
    """One image of a split and its labels ``(N, 6)``: ``[class, cx, cy, w, h, angle_deg]`` in image px.

    ``ignore`` ``(N,)`` flags labels marked ignore in the COCO file (:func:`synthgen.dataset.coco.is_ignored`):
    evaluation and the loss treat them as neither positive nor negative.
    """

    path: Path
    width: int
    height: int
    labels: np.ndarray
    image_id: int
    ignore: np.ndarray | None = None

    @property
    def targets(self) -> np.ndarray:
        """``(N, 7)``: the labels with their ignore flag (1.0 or 0.0) as a last column."""
        flags = np.zeros(len(self.labels)) if self.ignore is None else self.ignore.astype(np.float64)
        return np.hstack([self.labels, flags[:, None]])


def load_split(data_dir: str | Path, split: str) -> list[ImageRecord]:
    """Read ``DATA/annotations/instances_{split}.json`` and its images' paths (images are read lazily)."""
    data_dir = Path(data_dir)
    ann_path = data_dir / "annotations" / f"instances_{split}.json"
    if not data_dir.is_dir():
        raise UserError(f"--data {data_dir}: no such dataset folder; render one with 'synthgen render --out {data_dir}'")
    if not ann_path.is_file():
        raise UserError(f"no {ann_path}: --data must be a dataset folder written by `synthgen render` "
                        f"with a {split!r} split")
    try:
        coco = json.loads(ann_path.read_text())
        names = {c["id"]: c["name"] for c in coco["categories"]}
        unknown = sorted(set(names.values()) - set(CLASS_NAMES))
        if unknown:
            raise UserError(f"{ann_path}: unknown categories {unknown}; the detector knows {list(CLASS_NAMES)}")
        per_image: dict[int, list] = {im["id"]: [] for im in coco["images"]}
        for ann in coco["annotations"]:
            per_image[ann["image_id"]].append([CLASS_NAMES.index(names[ann["category_id"]]), *ann["rbox"],
                                               float(is_ignored(ann))])
        records = []
        for im in coco["images"]:
            table = np.array(per_image[im["id"]], dtype=np.float64).reshape(-1, 7)
            records.append(ImageRecord(data_dir / "images" / split / im["file_name"], int(im["width"]),
                                       int(im["height"]), table[:, :6], int(im["id"]), table[:, 6] > 0))
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"{ann_path} is not a COCO-rotated annotation file ({exc!r}); re-render the dataset") from exc
    return records


def read_image(path: Path) -> np.ndarray:
    """A dataset image as BGR uint8, or a UserError naming the file."""
    try:
        return read_picture(path)
    except PictureError as exc:
        raise UserError(f"cannot read dataset image {path} ({exc}): re-run the dataset's 'synthgen render' command, "
                        "which renders missing images again (delete a broken one first)") from None


def letterbox_matrix(width: int, height: int, size: int, canvas: tuple[int, int] | None = None) -> np.ndarray:
    """The similarity (2x3) that scales an image's longer side to ``size`` and centres it on a canvas of
    ``canvas`` = (width, height) px, by default the ``size`` square."""
    scale = size / max(width, height)
    canvas_w, canvas_h = canvas or (size, size)
    centre_in, centre_out = np.array([width - 1, height - 1]) / 2, np.array([canvas_w - 1, canvas_h - 1]) / 2
    return affine_similarity(scale, 0.0, centre_out - scale * centre_in)


def warp(image: np.ndarray, A: np.ndarray, canvas: int | tuple[int, int]) -> np.ndarray:
    """The image mapped by ``A`` onto a canvas of ``canvas`` px (a square side, or (width, height)),
    uncovered pixels grey."""
    size = canvas_size(canvas)
    return cv2.warpAffine(image, np.asarray(A, dtype=np.float64)[:2], size, flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(PAD_VALUE,) * 3)


@dataclass(frozen=True)
class Augmentation:
    """Ranges of the random training transforms."""

    scale: tuple[float, float] = (0.75, 1.25)
    # at most this fraction of the canvas, and only as far as the image and the canvas stay nested (a crop or
    # a margin, never an image edge across the canvas), never pushing a label's part in the image out
    translate: float = 0.25
    flips: bool = True  # left-right only: a mirror keeps the table's up
    hue: float = 0.015  # fraction of the hue circle
    saturation: float = 0.5  # multiplicative: 1 +- this
    value: float = 0.3
    mosaic: float = 0.0  # the chance that an item is a mosaic of four images (:func:`mosaic`)
    #: where the quadrants meet, as fractions of the canvas: no quadrant is thinner than a fifth of it
    mosaic_junction: tuple[float, float] = (0.2, 0.8)


def canvas_size(canvas: int | tuple[int, int]) -> tuple[int, int]:
    """(width, height) of a canvas given as a square's side or as (width, height)."""
    return (int(canvas), int(canvas)) if isinstance(canvas, (int, np.integer)) else (int(canvas[0]), int(canvas[1]))


def fitted_canvas(width: int, height: int, size: int) -> tuple[int, int]:
    """The smallest canvas of multiples of 32 that holds a ``width`` x ``height`` image letterboxed to ``size``."""
    scale = size / max(width, height)
    return int(np.ceil(scale * width / 32) * 32), int(np.ceil(scale * height / 32) * 32)


def training_canvas(records: list[ImageRecord], size: int) -> tuple[int, int]:
    """The training canvas (width, height): the fitted rectangle when all ``records`` share one image
    shape (the usual rendered or captured set), else the ``size`` square."""
    shapes = {(r.width, r.height) for r in records}
    return fitted_canvas(*shapes.pop(), size) if len(shapes) == 1 else (size, size)


def augment_matrix(rng: np.random.Generator, canvas: int | tuple[int, int], points: np.ndarray,
                   aug: Augmentation, frame: np.ndarray) -> np.ndarray:
    """A random similarity (3x3) on the canvas (a square's side, or (width, height)) that keeps all of
    ``points`` (M, 2) (canvas px) on it, and the image's ``frame`` (2, 2: its top-left and bottom-right pixel
    edges, canvas px) nested with it on each axis: zoomed in, the image still fills the canvas; zoomed out, it
    lies wholly on it. No image edge crosses the canvas, as a camera's frame never does when the detector runs."""
    width, height = canvas_size(canvas)
    extent = np.array([width - 1, height - 1], dtype=np.float64)
    centre = extent / 2
    scale = rng.uniform(*aug.scale)
    lo, hi = -aug.translate * (extent + 1), aug.translate * (extent + 1)
    if len(points):
        c_min, c_max = points.min(axis=0), points.max(axis=0)
        scale = min(scale, *(extent / np.maximum(c_max - c_min, 1e-9)))
    # the shifts that put the scaled frame's first, then its last edge on the canvas's: between them they nest
    first = -0.5 - (centre + scale * (frame[0] - centre))
    last = extent + 0.5 - (centre + scale * (frame[1] - centre))
    lo, hi = np.maximum(lo, np.minimum(first, last)), np.minimum(hi, np.maximum(first, last))
    if len(points):
        # after scaling about the centre, the translation range that keeps every point on the canvas
        feasible_lo = -(centre + scale * (c_min - centre))
        feasible_hi = extent - (centre + scale * (c_max - centre))
        lo, hi = np.maximum(lo, feasible_lo), np.minimum(hi, feasible_hi)
        empty = lo > hi
        lo[empty] = hi[empty] = np.clip(0.0, feasible_lo, feasible_hi)[empty]
    t = rng.uniform(lo, hi)
    M = as_homogeneous(affine_similarity(scale, 0.0, centre * (1 - scale) + t))
    if aug.flips and rng.random() < 0.5:
        M = as_homogeneous(affine_flip_lr(width)) @ M
    return M


def hsv_jitter(image: np.ndarray, rng: np.random.Generator, aug: Augmentation) -> np.ndarray:
    """Random hue shift and saturation/value gains (BGR uint8 in and out)."""
    dh = rng.uniform(-aug.hue, aug.hue) * 180
    gain_s, gain_v = rng.uniform(1 - aug.saturation, 1 + aug.saturation), rng.uniform(1 - aug.value, 1 + aug.value)
    x = np.arange(256, dtype=np.float64)
    lut_h = np.mod(x + dh, 180).astype(np.uint8)
    lut_s = np.clip(x * gain_s, 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gain_v, 0, 255).astype(np.uint8)
    h, s, v = cv2.split(cv2.cvtColor(image, cv2.COLOR_BGR2HSV))
    hsv = cv2.merge([cv2.LUT(h, lut_h), cv2.LUT(s, lut_s), cv2.LUT(v, lut_v)])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def prepare(image: np.ndarray, labels: np.ndarray, size: int, rng: np.random.Generator | None = None,
            aug: Augmentation = Augmentation(), canvas: tuple[int, int] | None = None,
            ignore: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Letterbox (and, given ``rng``, augment) one image and its labels ``(N, 6)``: the longer side scaled
    to ``size``, centred on ``canvas`` (width, height; default the ``size`` square), which must hold it.
    The augmentation keeps every label's part inside the image on the canvas, but those ``ignore`` flags
    (neither targets nor false positives, so they may leave it): a whole label stays whole, and a top the
    image's border cuts stays cut there, as a camera's frame cuts it when the detector runs. (Keeping the
    whole of such a label on the canvas instead shifted the image off the canvas's edge beside every cut
    top, which the detector never sees.) Nor does any shift move an image edge across the canvas: zoomed
    in, the image fills the canvas; zoomed out, all of it is on the canvas (:func:`augment_matrix`).

    Returns the canvas image (height, width, 3), the labels in canvas px, and the similarity A (2x3) that
    maps image px to canvas px (its inverse brings detections back).
    """
    h, w = image.shape[:2]
    canvas = canvas or (size, size)
    A = as_homogeneous(letterbox_matrix(w, h, size, canvas))
    labels = np.asarray(labels, dtype=np.float64).reshape(-1, 6)
    if rng is not None:
        kept = labels if ignore is None else labels[~np.asarray(ignore, dtype=bool)]
        in_image = np.clip(rbox_to_polygon(kept[:, 1:]).reshape(-1, 2), 0, (w - 1, h - 1))
        frame = affine_points([[-0.5, -0.5], [w - 0.5, h - 0.5]], A)
        A = augment_matrix(rng, canvas, affine_points(in_image, A), aug, frame) @ A
    canvas = warp(image, A, canvas)
    if rng is not None:
        canvas = hsv_jitter(canvas, rng, aug)
    out = labels.copy()
    if len(out):
        out[:, 1:] = transform_rbox(labels[:, 1:], A)
    return canvas, out, A[:2]


def mosaic(tiles: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator, aug: Augmentation
           ) -> tuple[np.ndarray, np.ndarray]:
    """YOLOv4's mosaic of four prepared canvases ``(image, labels (N, 7) with ignore last)``: a junction
    point is drawn on the canvas, and tile k fills the quadrant k (top-left, top-right, bottom-left,
    bottom-right) that meets it with a window of its own drawn at random.

    Each object stays at its scale; only the quadrants' edges cut. A label wholly inside its quadrant is
    kept, a label outside it is dropped, and a label the edge cuts is flagged ignore: the visible part of
    a cut top is neither an ellipse nor a rectangle, so it is neither a target nor a background.
    """
    height, width = tiles[0][0].shape[:2]
    xj = int(round(rng.uniform(*aug.mosaic_junction) * width))
    yj = int(round(rng.uniform(*aug.mosaic_junction) * height))
    out, kept = np.empty_like(tiles[0][0]), []
    for k, (image, labels) in enumerate(tiles):
        right, bottom = k % 2, k // 2
        x0, x1 = (xj, width) if right else (0, xj)
        y0, y1 = (yj, height) if bottom else (0, yj)
        ox, oy = int(rng.integers(x1 - width, x0 + 1)), int(rng.integers(y1 - height, y0 + 1))  # tile px + o = canvas px
        out[y0:y1, x0:x1] = image[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
        if not len(labels):
            continue
        labels = labels.copy()
        labels[:, 1:3] += (ox, oy)
        corners = rbox_to_polygon(labels[:, 1:6])
        lo, hi = corners.min(axis=1), corners.max(axis=1)
        inside = np.all((lo >= (x0 - 0.5, y0 - 0.5)) & (hi <= (x1 - 0.5, y1 - 0.5)), axis=1)
        touching = np.all((hi >= (x0 - 0.5, y0 - 0.5)) & (lo <= (x1 - 0.5, y1 - 0.5)), axis=1)
        labels[~inside, 6] = 1.0
        kept.append(labels[touching])
    return out, np.concatenate(kept) if kept else np.zeros((0, 7))


class RboxDataset(torch.utils.data.Dataset):
    """Letterboxed (and optionally augmented) images as uint8 (3, H, W) BGR tensors on ``canvas`` (W, H;
    default the ``size`` square) with (N, 7) labels ``[class, cx, cy, w, h, angle_deg, ignore]`` in canvas px.

    Augmentation of item i in epoch e draws from ``default_rng([seed, e, i])`` alone, so a resumed run
    sees exactly the images an uninterrupted one would.
    """

    def __init__(self, records: list[ImageRecord], size: int, augment: Augmentation | None = None, seed: int = 0,
                 canvas: tuple[int, int] | None = None):
        self.records, self.size, self.augment, self.seed, self.epoch = records, size, augment, seed, 0
        self.canvas = canvas

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int):
        rng = np.random.default_rng([self.seed, self.epoch, i]) if self.augment is not None else None
        if rng is not None and self.augment.mosaic > 0 and rng.random() < self.augment.mosaic:
            others = rng.integers(len(self.records), size=3)
            canvas, labels = mosaic([self.prepared(j, rng) for j in (i, *others)], rng, self.augment)
        else:
            canvas, labels = self.prepared(i, rng)
        return torch.from_numpy(np.ascontiguousarray(canvas.transpose(2, 0, 1))), torch.from_numpy(labels).float()

    def prepared(self, i: int, rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
        """Record ``i`` letterboxed (and augmented with ``rng``), with its (N, 7) labels, ignore flag last."""
        rec = self.records[i]
        canvas, labels, _ = prepare(read_image(rec.path), rec.labels, self.size, rng, self.augment or Augmentation(),
                                    self.canvas, rec.targets[:, 6] > 0)
        return canvas, np.hstack([labels, rec.targets[:, 6:]])


def collate(batch):
    """Stack images; concatenate labels with their batch index in front -> (N, 8), ignore flag last."""
    images = torch.stack([im for im, _ in batch])
    labels = [torch.cat([torch.full((len(l), 1), float(i)), l], dim=1) for i, (_, l) in enumerate(batch)]
    return images, torch.cat(labels) if labels else torch.zeros((0, 8))


def canvas_label_sizes(records: list[ImageRecord], size: int) -> np.ndarray:
    """Every label's (w, h) after letterboxing to ``size`` (ignored labels left out): what the anchors must fit."""
    wh = [rec.labels[rec.targets[:, 6] == 0, 3:5] * (size / max(rec.width, rec.height)) for rec in records]
    return np.concatenate(wh) if wh else np.zeros((0, 2))
