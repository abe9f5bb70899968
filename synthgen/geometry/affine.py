"""Pixel-space affine maps (2x3, ``new = A @ [u, v, 1]``) for pasting sprites and augmenting images.

Each builder returns the map that moves a pixel of the source image to where the matching image
operation puts it, under the pixel-centre convention of :mod:`synthgen.geometry` (pixel ``(0, 0)``
is the centre of the top-left pixel, so a left-right flip maps ``u`` to ``width - 1 - u``).
Labels follow with :func:`~synthgen.geometry.transform_rbox` / :func:`~synthgen.geometry.transform_conic`.
"""

from __future__ import annotations

import numpy as np


def as_homogeneous(A):
    """A 2x3 affine or 3x3 homography as a 3x3 matrix (float64)."""
    A = np.asarray(A, dtype=np.float64)
    if A.shape == (3, 3):
        return A
    if A.shape == (2, 3):
        return np.vstack([A, [0.0, 0.0, 1.0]])
    raise ValueError(f"expected a 2x3 affine or 3x3 homography, got shape {A.shape}")


def affine_points(points, A):
    """``points`` (..., 2) moved by the affine ``A`` (2x3, or a 3x3 affine)."""
    A = np.asarray(A, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ A[:2, :2].T + A[:2, 2]


def affine_similarity(scale=1.0, angle_deg=0.0, translation=(0.0, 0.0)):
    """``new = scale * R(angle) @ old + translation``; ``angle`` turns +x toward +y (the rbox sense)."""
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    tx, ty = translation
    return np.array([[scale * c, -scale * s, tx], [scale * s, scale * c, ty]], dtype=np.float64)


def affine_flip_lr(width):
    """The map of ``image[:, ::-1]`` (``cv2.flip(image, 1)``) for an image ``width`` pixels wide."""
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0]])

