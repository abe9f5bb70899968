"""Ellipses as rboxes and as conics, and the exact map between the two forms.

Conics returned here are scaled to unit Frobenius norm with a positive-definite upper-left 2x2
block, so ``x^T C x < 0`` inside the ellipse and ``> 0`` outside; inputs may have any scale or sign.
"""

from __future__ import annotations

import numpy as np

from synthgen.geometry.affine import as_homogeneous
from synthgen.geometry.rbox import _as_rboxes, normalize_rbox, rbox_axes


def normalize_conic(C):
    """``C`` (``(3, 3)`` or ``(N, 3, 3)``) symmetrised, at unit Frobenius norm, sign so the 2x2 block has trace > 0."""
    C = np.asarray(C, dtype=np.float64)
    C = (C + np.swapaxes(C, -1, -2)) / 2
    sign = np.where(C[..., 0, 0] + C[..., 1, 1] < 0, -1.0, 1.0)
    norm = np.linalg.norm(C, axis=(-2, -1))
    if np.any(norm == 0):
        raise ValueError("the zero matrix is not a conic")
    return C * (sign / norm)[..., None, None]


def ellipse_to_conic(rbox):
    """The conic ``C`` ``(3, 3)`` (or ``(N, 3, 3)``) of the ellipse inscribed in ``rbox``."""
    rbox = _as_rboxes(rbox)
    e_u, e_v = rbox_axes(rbox)
    a2, b2 = (rbox[..., 2] / 2) ** 2, (rbox[..., 3] / 2) ** 2
    if np.any(a2 * b2 <= 0):
        raise ValueError("an ellipse needs w > 0 and h > 0")
    M = (e_u[..., :, None] * e_u[..., None, :]) / a2[..., None, None] + (
        e_v[..., :, None] * e_v[..., None, :]
    ) / b2[..., None, None]
    c = rbox[..., 0:2]
    Mc = np.einsum("...ij,...j->...i", M, c)
    C = np.zeros(rbox.shape[:-1] + (3, 3))
    C[..., :2, :2] = M
    C[..., :2, 2] = -Mc
    C[..., 2, :2] = -Mc
    C[..., 2, 2] = np.einsum("...i,...i->...", c, Mc) - 1.0
    return normalize_conic(C)


def conic_to_ellipse(C, tol=1e-12):
    """The rbox (normal form) of the real ellipse ``x^T C x = 0``; ``C`` is ``(3, 3)`` or ``(N, 3, 3)``.

    Raises ``ValueError`` when ``C`` is not a real, non-degenerate ellipse (a hyperbola or parabola,
    e.g. a circle partly behind the camera; an imaginary ellipse; a line pair).
    """
    C = normalize_conic(C)
    M, m, f = C[..., :2, :2], C[..., :2, 2], C[..., 2, 2]
    det = np.linalg.det(M)
    if np.any(det <= tol * np.einsum("...ii->...", M) ** 2):
        raise ValueError("conic is not an ellipse (its quadratic part is not definite)")
    centre = -np.linalg.solve(M, m[..., None])[..., 0]
    k = f + np.einsum("...i,...i->...", m, centre)  # value of x^T C x at the centre
    if np.any(k >= 0):
        raise ValueError("conic is an imaginary or degenerate ellipse (no real points)")
    lam, vec = np.linalg.eigh(M / -k[..., None, None])  # ascending: lam[0] belongs to the major axis
    major = vec[..., :, 0]
    rbox = np.concatenate(
        [
            centre,
            (2 / np.sqrt(lam[..., 0]))[..., None],
            (2 / np.sqrt(lam[..., 1]))[..., None],
            np.degrees(np.arctan2(major[..., 1], major[..., 0]))[..., None],
        ],
        axis=-1,
    )
    return normalize_rbox(rbox)


def transform_conic(C, A):
    """The conic mapped by a pixel-space affine map or homography ``A`` (2x3 or 3x3, ``new = A @ old``).

    Points move as ``x' = A x``, so the conic becomes ``A^-T C A^-1``; exact for any ``A``.
    """
    A_inv = np.linalg.inv(as_homogeneous(A))
    return normalize_conic(A_inv.T @ np.asarray(C, dtype=np.float64) @ A_inv)


def ellipse_to_polygon(rbox, n=64, area_preserving=False):
    """``n`` points ``(n, 2)`` (or ``(N, n, 2)``) on the ellipse of ``rbox``, clockwise on screen.

    Vertices sit at equal steps of the eccentric anomaly ``t`` (``c + a cos t e_u + b sin t e_v``,
    starting on the +``e_u`` end of the major axis), so the polygon is the ellipse's inscribed
    n-gon. With ``area_preserving`` the vertices move out by ``sqrt(dt / sin dt)`` so the polygon has
    the ellipse's exact area ``pi w h / 4`` -- the better stand-in for areas and IoU.
    """
    rbox = _as_rboxes(rbox)
    e_u, e_v = rbox_axes(rbox)
    t = 2 * np.pi * np.arange(n) / n
    k = np.sqrt((2 * np.pi / n) / np.sin(2 * np.pi / n)) if area_preserving else 1.0
    a = k * rbox[..., 2, None, None] / 2
    b = k * rbox[..., 3, None, None] / 2
    return (
        rbox[..., None, 0:2]
        + a * np.cos(t)[:, None] * e_u[..., None, :]
        + b * np.sin(t)[:, None] * e_v[..., None, :]
    )
