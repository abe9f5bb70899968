"""Online tracking of detected faces across video frames: an id per object and its rbox smoothed by the
paper's 10-frame median, computed as the frames arrive (no look-ahead).

Each frame's detections are matched to the live tracks of the same shape by the IoU of the detection
with the track's last detection (rectangle or ellipse IoU of :mod:`synthgen.geometry`), by the
Hungarian assignment; pairs below ``min_iou`` never match. A matched track appends the detection to its
window of the last ``window`` boxes, and its smoothed box is their median
(:func:`synthgen.geometry.median_rbox`, the angle under the shape's symmetry period). A detection whose
centre lies more than ``reset_frac`` of the object's smaller side away from the median starts the
window afresh: the object was moved, and a median over where it was would lag five frames behind a
slid can. An unmatched detection opens a new track; a track unmatched for ``max_age`` frames ends.
Ids count up from 1 and are never reused.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from synthgen.geometry import angle_period, median_rbox, shape_iou_matrix

WINDOW = 10  # the paper's median over 10 detections


@dataclass(frozen=True)
class TrackedDetection:
    """One detection of one frame with its track: ``rbox`` smoothed, ``detected_rbox`` as detected."""

    track_id: int
    shape: str
    rbox: np.ndarray
    detected_rbox: np.ndarray
    score: float

    def to_json(self) -> dict:
        return {"id": self.track_id, "shape": self.shape, "rbox": [round(float(v), 3) for v in self.rbox],
                "detected_rbox": [round(float(v), 3) for v in self.detected_rbox], "score": round(self.score, 4)}


@dataclass
class Track:
    """A tracked object: its id, shape, the window of its last detections, their median, frames unseen."""

    track_id: int
    shape: str
    window: int
    boxes: deque = field(default_factory=deque)
    median: np.ndarray | None = None
    missed: int = 0

    @property
    def last(self) -> np.ndarray:
        return self.boxes[-1]

    def add(self, rbox: np.ndarray, reset_frac: float) -> np.ndarray:
        """Take one detection into the window (restarting it if the object moved); the new median."""
        if self.median is not None and np.hypot(*(rbox[:2] - self.median[:2])) > reset_frac * min(self.median[3],
                                                                                                  rbox[3]):
            self.boxes.clear()
        self.boxes.append(np.asarray(rbox, dtype=np.float64))
        while len(self.boxes) > self.window:
            self.boxes.popleft()
        r = np.array(self.boxes)
        self.median = median_rbox(r, angle_period(self.shape, np.median(r[:, 2]), np.median(r[:, 3])))
        self.missed = 0
        return self.median


class Tracker:
    """``update(detections)`` once per frame -> the frame's detections with track ids and smoothed rboxes.

    ``detections`` are objects with ``shape``, ``rbox`` and ``score`` (:class:`detector.detect.Detection`).

    The two thresholds are chosen, not fitted to data; what they allow follows from the geometry:

    * ``min_iou`` 0.2: the most an object may move between frames and keep its track. Two equal rectangles
      shifted along their shorter side keep IoU ``(h - d) / (h + d)``, 0.2 at ``d = 2h/3``; equal ellipses
      reach 0.2 at ``d = 0.55 h`` (computed with :func:`synthgen.geometry.shape_iou_matrix`; the tracker
      tests check both). So a 40 px can at 25 FPS is followed up to about 550 px/s, and detections that do
      not overlap never match.
    * ``reset_frac`` 0.25: the most the smoothed box lags behind a moving object, as a fraction of its
      smaller side, since the window restarts once a detection is that far from the median (the video test
      checks the lag). It must stay above a still object's centre jitter, or one outlier restarts the
      window: the classical detector's jitter on that test's mp4v clip is 0.02 px on a 49 px box; a
      trained detector's is not measured yet.
    """

    def __init__(self, window: int = WINDOW, min_iou: float = 0.2, max_age: int = 10, reset_frac: float = 0.25):
        self.window, self.min_iou, self.max_age, self.reset_frac = window, min_iou, max_age, reset_frac
        self.tracks: list[Track] = []
        self.next_id = 1

    def update(self, detections) -> list[TrackedDetection]:
        out = []
        matched: set[int] = set()
        for shape in sorted({d.shape for d in detections}):
            dets = [d for d in detections if d.shape == shape]
            tracks = [t for t in self.tracks if t.shape == shape]
            pairs = []
            if tracks:
                iou = shape_iou_matrix(np.array([t.last for t in tracks]), np.array([d.rbox for d in dets], np.float64),
                                       shape).numpy()
                rows, cols = linear_sum_assignment(-iou)
                pairs = [(r, c) for r, c in zip(rows, cols) if iou[r, c] >= self.min_iou]
            assigned = {c: tracks[r] for r, c in pairs}
            for k, det in enumerate(dets):
                track = assigned.get(k)
                if track is None:
                    track = Track(self.next_id, shape, self.window)
                    self.next_id += 1
                    self.tracks.append(track)
                rbox = np.asarray(det.rbox, dtype=np.float64)
                smoothed = track.add(rbox, self.reset_frac)
                matched.add(track.track_id)
                out.append(TrackedDetection(track.track_id, shape, smoothed, rbox, float(det.score)))
        for t in self.tracks:
            if t.track_id not in matched:
                t.missed += 1
        self.tracks = [t for t in self.tracks if t.missed < self.max_age]
        return sorted(out, key=lambda d: d.track_id)
