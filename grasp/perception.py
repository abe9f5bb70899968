"""What the robot sees: top-face detections over a short stream of RGB-D frames from the cell's camera.

Two sources of detections answer the same call, so that perception failures can be told apart from
control failures:

* ``oracle`` -- the labels the dataset would hold, projected from the simulator's ground truth through
  :mod:`synthgen.geometry` (a cylinder's top circle -> the image conic -> its ellipse; a box's top face
  -> the projected quadrilateral -> its best rotated rectangle), for every top face at least half
  visible in the frame (by the renderer's per-pixel body ids) and inside the image.
* ``detector`` -- the trained network, ``detector.load(W).detect(image_bgr, conf=...)`` with a score
  threshold per shape, chosen by ``synthgen grasp tune`` on tuning seeds that the evaluation never uses
  (:mod:`grasp.tuning`); a face must still be found in half the frames and have its top above the
  table in depth (:func:`grasp.grasp_pose.locate_face`). Faces found below the thresholds, down to
  ``GUESS_CONF``, are kept as guesses: a still look grasps the best of them when no confident face can be
  grasped (nothing seen, or every seen face blocked by a neighbour the detector missed). The ``classical``
  OpenCV baseline keeps its own threshold (its score is a fit quality) and makes no guesses.

Both take ``refit``: whether a box's top face is refit from depth (:func:`grasp.grasp_pose.refit_top_face`)
or kept as perceived -- the report sets detector mode with and without it beside the oracle.

The paper takes the median over 10 detections from the live stream. The scene is still while the arm
waits, so its stream is one rendered view seen through the sensor 10 times: each frame gets its own
colour noise (the detector sees 10 different images) and its own depth noise and holes. Detections
of the frames are grouped by centre distance into :class:`Seen` faces; a face counts when it is found
in at least half of the frames, and its rbox is the per-parameter median (angles about their own
median under the 180-degree period of :func:`synthgen.geometry.angle_diff_deg`).
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from grasp.camera import RGBD, noisy_depth, view_holes
from grasp.cell import Cell, top_face
from synthgen.geometry import (conic_to_ellipse, ellipse_to_polygon, median_rbox, normalize_rbox, polygon_to_rbox,
                               project_circle, project_points, rbox_to_polygon)

PERCEPTION_MODES = ("detector", "oracle")
#: The detector the cell perceives with unless told: `make cell-train`'s, trained on views of the cell's own
#: table (bench/GRASP.md: 114 of 120 single picks against 102 for one trained on the demo backgrounds).
DEFAULT_WEIGHTS = Path("runs/cell/best.pt")
N_FRAMES = 10
MIN_VISIBLE = 0.5
COLOUR_NOISE_SIGMA = 2.0  # grey levels, per pixel and frame
#: torch threads the cell detects with: its frames come one at a time between physics steps, and on 2 shared
#: cores a 672x376 frame of the cpu preset took 50 ms on one thread but 0.6-1.2 s on two (machine load 7;
#: measured once on 2026-12-15 on the 2-core dev machine, not a bench figure).
DETECT_THREADS = 1
#: The score down to which a still look keeps its detector's faces as guesses: taken, best score first, only when
#: no face above the tuned thresholds can be grasped (:func:`grasp.trials.attempt_pick`). A design constant, not
#: tuned: a guess must still be found in half of the look's 10 frames.
GUESS_CONF = 0.05


@dataclass(frozen=True)
class Label:
    """One top face in one frame: ``shape`` "ellipse" | "rectangle", ``rbox`` (px), ``score``."""

    shape: str
    rbox: np.ndarray
    score: float


@dataclass(frozen=True)
class Seen:
    """A face found in the stream: the median rbox of its detections and in how many frames it was found."""

    shape: str
    rbox: np.ndarray
    score: float
    frames: int


@dataclass(frozen=True)
class Stream:
    """The frames of one look: noise-free render, per-frame colour (BGR) and depth images."""

    truth: RGBD
    colour_bgr: tuple[np.ndarray, ...]
    depth_m: tuple[np.ndarray, ...]


def capture_stream(cell: Cell, depth_noise: str, rng: np.random.Generator, n_frames: int = N_FRAMES,
                   colour_frames: int | None = None) -> Stream:
    """Render the cell once and pass it through the sensor ``n_frames`` times (colour and depth noise).

    ``colour_frames`` (default all) limits how many noisy colour images are made: the oracle reads none.
    """
    truth = cell.capture()
    glossy = frozenset(uid for uid, p in cell.placed.items() if p.glossy)
    bgr = truth.rgb[..., ::-1].astype(np.float32)
    colour = []
    for _ in range(n_frames if colour_frames is None else colour_frames):
        noise = rng.standard_normal(truth.rgb.shape, dtype=np.float32) * COLOUR_NOISE_SIGMA
        colour.append(np.clip(bgr + noise, 0, 255).astype(np.uint8))
    holes = view_holes(truth, cell.camera, glossy, cell.lighting) if depth_noise != "none" else None
    depth = [noisy_depth(truth, cell.camera, depth_noise, rng, glossy, cell.lighting, holes=holes)
             for _ in range(n_frames)]
    return Stream(truth, tuple(colour), tuple(depth))


def face_outline_px(cell: Cell, face: dict, T_world_obj: np.ndarray) -> tuple[str, np.ndarray, np.ndarray]:
    """(shape, rbox, outline polygon (N, 2)) of a labelled face in the cell camera's image."""
    cam = cell.camera
    if face["shape"] == "circle":
        C = project_circle(cam.K, cam.T_cam_world @ T_world_obj, np.asarray(face["centre"], float),
                           np.asarray(face["normal"], float), float(face["radius"]))
        rbox = normalize_rbox(conic_to_ellipse(C))
        return "ellipse", rbox, ellipse_to_polygon(rbox)
    c = np.asarray(face["centre"], float)
    u, v = (np.asarray(e, float) for e in face["half_edges"])
    corners_obj = np.array([c + u + v, c - u + v, c - u - v, c + u - v])
    corners_world = (T_world_obj[:3, :3] @ corners_obj.T).T + T_world_obj[:3, 3]
    poly = project_points(cam.K, cam.T_cam_world, corners_world)
    return "rectangle", normalize_rbox(polygon_to_rbox(poly)), poly


def oracle_labels(cell: Cell, truth: RGBD) -> dict[int, Label]:
    """Ground-truth labels of the visible top faces, by body id."""
    H, W = truth.body_id.shape
    out = {}
    for uid in sorted(cell.placed):
        T = cell.object_pose(uid)
        face = top_face(cell.placed[uid].obj.primitive, T)
        if face is None:
            continue
        shape, rbox, poly = face_outline_px(cell, face, T)
        if poly[:, 0].min() < 0 or poly[:, 1].min() < 0 or poly[:, 0].max() > W - 1 or poly[:, 1].max() > H - 1:
            continue
        mask = polygon_mask((H, W), poly)
        area = int(mask.sum())
        if area and (mask & (truth.body_id == uid)).sum() >= MIN_VISIBLE * area:
            out[uid] = Label(shape, rbox, 1.0)
    return out


class OraclePerception:
    """Labels from the simulator's ground truth (see the module docstring)."""

    name = "oracle"
    colour_frames = 1  # it reads the simulator, not the images (one is kept for the failure strip)

    def __init__(self, refit: bool = True):
        self.refit = refit

    def detections(self, cell: Cell, stream: Stream) -> list[list[Label]]:
        labels = list(oracle_labels(cell, stream.truth).values())
        return [labels for _ in stream.depth_m]

    def confident(self, label: Label) -> bool:
        return True

    def detect_stream(self, cell: Cell, stream: Stream) -> list[list[Label]]:
        return self.detections(cell, stream)


def detection_threads(perception: str):
    """The block runs with ``DETECT_THREADS`` torch threads in detector mode (the oracle imports no torch)."""
    if perception != "detector":
        return nullcontext()
    from detector.detect import torch_threads

    return torch_threads(DETECT_THREADS)


class DetectorPerception:
    """The trained rotated detector, run on every frame of the stream."""

    name = "detector"
    colour_frames = None  # every frame

    def __init__(self, weights, conf: dict[str, float] | None = None, refit: bool = True, device: str = "auto"):
        """``conf``: the score threshold per shape (``grasp tune``); ignored by the classical baseline."""
        from detector.detect import load  # torch is imported only on this path

        self.model = load(weights, device=device)
        self.conf = None if str(weights) == "classical" else dict(conf)
        self.refit = refit

    def _detect(self, stream: Stream, floor: float) -> list[list[Label]]:
        found = [self.model.detect(bgr) if self.conf is None else self.model.detect(bgr, conf=floor)
                 for bgr in stream.colour_bgr]
        return [[Label(d.shape, np.asarray(d.rbox, float), float(d.score)) for d in dets] for dets in found]

    def detections(self, cell: Cell, stream: Stream) -> list[list[Label]]:
        """Per frame, every detection down to ``GUESS_CONF`` (the classical baseline: its own threshold)."""
        return self._detect(stream, min(GUESS_CONF, *self.conf.values()) if self.conf else 0.0)

    def confident(self, label: Label) -> bool:
        """At or above its shape's tuned threshold."""
        return self.conf is None or label.score >= self.conf[label.shape]

    def detect_stream(self, cell: Cell, stream: Stream) -> list[list[Label]]:
        """Per frame, the confident detections (the feed's live frames: no guesses, so no lower floor)."""
        found = self._detect(stream, min(self.conf.values()) if self.conf else 0.0)
        return [[d for d in dets if self.confident(d)] for dets in found]


def same_place(a, b) -> bool:
    """Two faces (a :class:`Label` or :class:`Seen` each) are one: the same shape, their centres within half the
    smaller one's shorter side."""
    return a.shape == b.shape and np.hypot(*(a.rbox[:2] - b.rbox[:2])) < 0.5 * min(a.rbox[3], b.rbox[3])


def group_detections(per_frame: list[list[Label]], min_frames: int | None = None) -> list[Seen]:
    """Group the frames' detections into faces (same shape, centres within half the smaller side); medians."""
    n = len(per_frame)
    min_frames = (n + 1) // 2 if min_frames is None else min_frames
    groups: list[list[Label]] = []
    for labels in per_frame:
        for lab in sorted(labels, key=lambda d: -d.score):
            for g in groups:
                if same_place(g[0], lab):
                    g.append(lab)
                    break
            else:
                groups.append([lab])
    seen = []
    for g in groups:
        if len(g) < min_frames:
            continue
        rbox = median_rbox([d.rbox for d in g])
        seen.append(Seen(g[0].shape, rbox, float(np.mean([d.score for d in g])), len(g)))
    return sorted(seen, key=lambda s: -s.score)


def face_polygon_px(seen: Seen) -> np.ndarray:
    """The outline of a seen face in pixels (rectangle corners or a 64-gon of the ellipse)."""
    return rbox_to_polygon(seen.rbox) if seen.shape == "rectangle" else ellipse_to_polygon(seen.rbox)


def polygon_mask(shape: tuple[int, int], polygon_px: np.ndarray) -> np.ndarray:
    """The pixels (bool, ``shape``) inside a polygon (N, 2) given in pixels, its vertices at quarter-pixel precision."""
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(np.asarray(polygon_px) * 4).astype(np.int32)], 1, shift=2)
    return mask.astype(bool)
