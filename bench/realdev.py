"""Real-dev, the smoke signal of sim-to-real: how many of the hand-marked required tops of
``../shared/data/real-dev`` (four real YCB-Video frames) a checkpoint finds, and how many strays it fires.

A required top is found by a detection of its class with score >= :data:`SCORE` and IoU >= :data:`FOUND_IOU`
with the mark (rotated rectangle or ellipse IoU of :mod:`synthgen.geometry`); a stray is a detection at that
score whose IoU with every mark of its class, optional ones included (oblique slivers, lying cans, a mug's rim),
is under :data:`STRAY_IOU`: the marks are by eye, to about 8 px and 15 %. Four frames rank nothing: read it as
a sign, beside held-out synthetic sets.

``python -m bench.realdev RUN/best.pt [...]``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2

from bench import SHARED

REAL_DEV = SHARED / "real-dev"
SCORE, FOUND_IOU, STRAY_IOU = 0.5, 0.5, 0.3


def _overlap(detection, mark: dict) -> float:
    """IoU of a detection with a mark of its class (0 for a mark of the other class)."""
    from synthgen.geometry.iou import ellipse_iou, rbox_iou

    if detection.shape != mark["shape"]:
        return 0.0
    return (ellipse_iou if mark["shape"] == "ellipse" else rbox_iou)(detection.rbox, mark["rbox"])


def real_dev_tops(weights: str | Path) -> dict:
    """``{"found", "required", "strays"}`` of ``weights`` on real-dev (its README: ``labels.json``)."""
    import detector

    frames = json.loads((REAL_DEV / "labels.json").read_text())["frames"]
    model = detector.load(weights, device="cpu")
    found = required = strays = 0
    for frame, marks in frames.items():
        detections = [d for d in model.detect(cv2.imread(str(REAL_DEV / f"{frame}-color.png"))) if d.score >= SCORE]
        for mark in marks:
            if mark["required"]:
                required += 1
                found += any(_overlap(d, mark) >= FOUND_IOU for d in detections)
        strays += sum(all(_overlap(d, mark) < STRAY_IOU for mark in marks) for d in detections)
    return {"found": found, "required": required, "strays": strays}


def main(argv: list[str]) -> None:
    if not REAL_DEV.is_dir():
        sys.exit(f"error: {REAL_DEV} is absent: real-dev lives in ../shared beside the project")
    for weights in argv:
        tops = real_dev_tops(weights)
        print(f"{weights}: {tops['found']} of {tops['required']} required tops at score {SCORE}, "
              f"{tops['strays']} strays")


if __name__ == "__main__":
    main(sys.argv[1:])
