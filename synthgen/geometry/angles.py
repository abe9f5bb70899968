"""Angle arithmetic under the rbox convention: differences modulo a shape's symmetry period."""

from __future__ import annotations

import numpy as np


def angle_diff_deg(a, b, period=180.0):
    """Signed smallest difference ``a - b`` in degrees, wrapped to ``[-period/2, period/2)``.

    ``period`` is the shape's angle symmetry (180 for a rectangle or ellipse, 90 for a square; see
    :func:`angle_period`); ``period = 0`` means every angle is equivalent (a circle) and gives 0.
    Broadcasts over arrays, ``period`` included.
    """
    a, b, period = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (a, b, period)))
    safe = np.where(period > 0, period, 1.0)
    wrapped = np.mod(a - b + safe / 2, safe) - safe / 2
    wrapped = np.where(wrapped >= safe / 2, wrapped - safe, wrapped)  # np.mod may round up to safe
    out = np.where(period > 0, wrapped, 0.0)
    return out[()] if out.ndim == 0 else out


def angle_period(shape, w, h, square_tol=0.05):
    """The angle period (degrees) of a labelled shape: the rotation that maps it onto itself.

    ``"rectangle"``: 180, or 90 for a square; ``"ellipse"``: 180, or 0 for a circle (any angle).
    A shape counts as square/circular when ``w - h <= square_tol * max(w, h)``. Broadcasts over
    ``w`` and ``h``.
    """
    w, h = np.broadcast_arrays(np.asarray(w, dtype=np.float64), np.asarray(h, dtype=np.float64))
    round_ = np.abs(w - h) <= square_tol * np.maximum(np.abs(w), np.abs(h))
    if shape == "rectangle":
        out = np.where(round_, 90.0, 180.0)
    elif shape == "ellipse":
        out = np.where(round_, 0.0, 180.0)
    else:
        raise ValueError(f"shape must be 'rectangle' or 'ellipse', got {shape!r}")
    return out[()] if out.ndim == 0 else out
