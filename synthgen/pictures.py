"""What every stage's pictures share: the label colours and an atomic PNG write."""

from __future__ import annotations

import os

import numpy as np

from synthgen.atomic import write_bytes

#: BGR colours of the label shapes, as in the paper's Fig. 1: pink ellipses, yellow rectangles.
SHAPE_COLOURS_BGR = {"ellipse": (180, 105, 255), "rectangle": (0, 255, 255)}


def write_png(path: str | os.PathLike, image_bgr: np.ndarray) -> None:
    """Encode ``image_bgr`` (H, W[, 3]) uint8 as PNG and write it to ``path`` atomically."""
    import cv2

    ok, png = cv2.imencode(".png", image_bgr)
    if not ok:
        raise OSError(f"OpenCV could not encode a {image_bgr.shape} image as PNG for {path}")
    write_bytes(path, png.tobytes())
