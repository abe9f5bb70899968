"""Rotated boxes ``[cx, cy, w, h, angle_deg]``: normal form, corners, similarity maps, fits to polygons.

A box's long axis runs along ``e_u = (cos a, sin a)`` and its short axis along ``e_v = (-sin a, cos a)``
(``a`` turns +x toward +y, the sense in which OpenCV draws). Every function takes one box ``(5,)`` or
a stack ``(N, 5)`` and returns the same leading shape.
"""

from __future__ import annotations

import numpy as np

from synthgen.geometry.affine import as_homogeneous
from synthgen.geometry.angles import angle_diff_deg

# Corners in cv2.boxPoints order, as (along e_u, along e_v) multiples of the half sizes.
_CORNER_SIGNS = np.array([[-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [1.0, 1.0]])


def _as_rboxes(rbox):
    rbox = np.asarray(rbox, dtype=np.float64)
    if rbox.shape[-1:] != (5,) or rbox.ndim > 2:
        raise ValueError(f"expected an rbox (5,) or (N, 5), got shape {rbox.shape}")
    return rbox


def wrap_angle_deg(angle):
    """Angles (degrees) wrapped into the rbox range [-90, 90)."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + 90.0, 180.0) - 90.0
    return np.where(wrapped >= 90.0, wrapped - 180.0, wrapped)  # np.mod can round up to 180


def normalize_rbox(rbox):
    """The same box in normal form: ``w >= h`` (swapping turns the angle by 90) and angle in [-90, 90)."""
    rbox = _as_rboxes(rbox).copy()
    w, h = np.abs(rbox[..., 2]), np.abs(rbox[..., 3])
    swap = w < h
    rbox[..., 2] = np.where(swap, h, w)
    rbox[..., 3] = np.where(swap, w, h)
    rbox[..., 4] = wrap_angle_deg(rbox[..., 4] + np.where(swap, 90.0, 0.0))
    return rbox


def median_rbox(rboxes, period=180.0):
    """The per-parameter median of boxes ``(N, 5)`` in normal form: one robust box for many sightings.

    Centre and sizes are plain medians; the angle is the first box's plus the median of every angle's
    difference from it under the shape's ``period`` (:func:`angle_diff_deg`), so sightings either side
    of the -90/90 wrap, or a square's quarter turns, do not average to a wrong angle.
    """
    r = _as_rboxes(rboxes).reshape(-1, 5)
    if not len(r):
        raise ValueError("median_rbox needs at least one box")
    angle = r[0, 4] + np.median(angle_diff_deg(r[:, 4], r[0, 4], period))
    return normalize_rbox(np.array([*np.median(r[:, :4], axis=0), angle]))


def rbox_axes(rbox):
    """Unit axis directions ``(e_u, e_v)``, each ``(..., 2)``: along ``w`` and along ``h``."""
    a = np.radians(_as_rboxes(rbox)[..., 4])
    c, s = np.cos(a), np.sin(a)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def rbox_to_polygon(rbox):
    """The four corners ``(4, 2)`` (or ``(N, 4, 2)``) in ``cv2.boxPoints`` order.

    The order runs clockwise on screen (positive shoelace area in pixel coordinates), starting at
    the corner at ``-w/2`` along ``e_u`` and ``+h/2`` along ``e_v``.
    """
    rbox = _as_rboxes(rbox)
    e_u, e_v = rbox_axes(rbox)
    half = rbox[..., None, 2:4] / 2 * _CORNER_SIGNS  # (..., 4, 2)
    return rbox[..., None, 0:2] + half[..., 0:1] * e_u[..., None, :] + half[..., 1:2] * e_v[..., None, :]


def transform_rbox(rbox, A, tol=1e-6):
    """The box mapped by a pixel-space similarity ``A`` (2x3 or 3x3; scale, rotation, translation, flip).

    Exact for rectangles and ellipses alike, because a similarity keeps right angles and axis ratios.
    A general affine map does not: map the polygon and refit it (:func:`polygon_to_rbox`) or map the
    conic (:func:`~synthgen.geometry.transform_conic`) instead; this raises ``ValueError`` for one.
    """
    rbox = _as_rboxes(rbox)
    A = as_homogeneous(A)
    # Scalar checks: this runs for every label of every pasted sprite (np.allclose cost more than the map).
    (a, b, _), (c, d, _), (g, h, k) = A.tolist()
    if abs(g) > 1e-9 or abs(h) > 1e-9 or abs(k - 1.0) > 1e-9:
        raise ValueError("transform_rbox needs an affine map; this is a projective homography")
    scale2 = abs(a * d - b * c)
    # L^T L = scale^2 I for a similarity: equal column norms, orthogonal columns.
    if scale2 == 0 or max(abs(a * a + c * c - scale2), abs(b * b + d * d - scale2), abs(a * b + c * d)) > tol * scale2:
        raise ValueError("transform_rbox needs a similarity (uniform scale, rotation, flip, translation)")
    L = A[:2, :2]
    scale = np.sqrt(scale2)
    e_u, _ = rbox_axes(rbox)
    new_e_u = e_u @ L.T
    out = rbox.copy()
    out[..., 0:2] = rbox[..., 0:2] @ L.T + A[:2, 2]
    out[..., 2:4] = rbox[..., 2:4] * scale
    out[..., 4] = np.degrees(np.arctan2(new_e_u[..., 1], new_e_u[..., 0]))
    return normalize_rbox(out)


def polygon_area(poly):
    """Area of a simple polygon ``(N, 2)`` (either orientation; shoelace about the first vertex)."""
    return abs(_signed_area(np.asarray(poly, dtype=np.float64)))


def _signed_area(poly):
    d = poly - poly[0]
    return 0.5 * float(np.sum(d[:-1, 0] * d[1:, 1] - d[1:, 0] * d[:-1, 1]))


def _polygon_moments(poly):
    """Area, centroid and central second moments (per unit area: xx, xy, yy) of a simple polygon."""
    origin = poly.mean(axis=0)
    p = poly - origin
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = cross.sum() / 2
    if abs(area) <= 1e-12 * max(1.0, float(np.abs(p).max()) ** 2):
        raise ValueError("polygon has no area; cannot fit a rotated box to it")
    cx = ((p[:, 0] + q[:, 0]) * cross).sum() / (6 * area)
    cy = ((p[:, 1] + q[:, 1]) * cross).sum() / (6 * area)
    sxx = ((p[:, 0] ** 2 + p[:, 0] * q[:, 0] + q[:, 0] ** 2) * cross).sum() / (12 * area)
    syy = ((p[:, 1] ** 2 + p[:, 1] * q[:, 1] + q[:, 1] ** 2) * cross).sum() / (12 * area)
    sxy = ((p[:, 0] * q[:, 1] + 2 * p[:, 0] * p[:, 1] + 2 * q[:, 0] * q[:, 1] + q[:, 0] * p[:, 1]) * cross).sum() / (
        24 * area
    )
    centroid = np.array([cx, cy])
    moments = np.array([sxx - cx * cx, sxy - cx * cy, syy - cy * cy])
    return abs(area), centroid + origin, moments


def min_area_rbox(poly):
    """The smallest rotated rectangle holding a convex polygon ``(N, 2)`` (normal form).

    One of its sides lies along an edge of the polygon (Freeman and Shapira), so every edge direction
    is tried. This is what Ultralytics' ``cv2.minAreaRect`` makes of a label's outline; unlike
    :func:`polygon_to_rbox` it holds the whole shape, and jumps from one edge to another as it turns.
    """
    poly = np.asarray(poly, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise ValueError(f"expected a polygon (N>=3, 2), got shape {poly.shape}")
    edges = np.roll(poly, -1, axis=0) - poly
    edges = edges[np.hypot(edges[:, 0], edges[:, 1]) > 1e-12]
    angles = np.arctan2(edges[:, 1], edges[:, 0])
    e_u = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (E, 2)
    e_v = np.stack([-e_u[:, 1], e_u[:, 0]], axis=1)
    u, v = e_u @ poly.T, e_v @ poly.T  # (E, N): the vertices along each frame's axes
    (u0, u1), (v0, v1) = (u.min(axis=1), u.max(axis=1)), (v.min(axis=1), v.max(axis=1))
    k = int(np.argmin((u1 - u0) * (v1 - v0)))
    centre = (u0[k] + u1[k]) / 2 * e_u[k] + (v0[k] + v1[k]) / 2 * e_v[k]
    return normalize_rbox(np.array([centre[0], centre[1], u1[k] - u0[k], v1[k] - v0[k], np.degrees(angles[k])]))


def polygon_to_rbox(poly, isotropy_scale=1.0):
    """The rotated rectangle that best stands for a polygon ``(N, 2)``, e.g. a box face's projected quad.

    Why moments: under perspective a rectangular face projects to a general quadrilateral, for which
    no rectangle is exact. The fit keeps the polygon's area centroid and its second moments along the
    box axes (a ``w x h`` rectangle has variances ``w^2/12`` and ``h^2/12``), so it uses the whole
    shape rather than its extreme points, moves continuously with the vertices (``cv2.minAreaRect``
    jumps from one edge to another), and returns an exact rectangle unchanged.

    The axes blend two estimates, both as 4-fold angle vectors so that the blend has no jump: the
    principal axes of inertia, and the length-weighted mean edge direction modulo 90 degrees. A
    square has no principal axes (isotropic inertia), and on perspective quads the edges give the
    better fit (mean IoU 0.92 against 0.87 for inertia alone, over views from 30-90 deg elevation),
    so inertia only gains weight ``rho^2 / (rho^2 + isotropy_scale^2)`` as the anisotropy
    ``rho = (l1 - l2) / (l1 + l2)`` of the inertia eigenvalues grows. The edge term assumes straight
    edges (a projected face), not the pixel staircase of a mask contour.
    """
    poly = np.asarray(poly, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise ValueError(f"expected a polygon (N>=3, 2), got shape {poly.shape}")
    _, centroid, (sxx, sxy, syy) = _polygon_moments(poly)
    # Inertia: a 2-fold angle vector (cos 2t, sin 2t) * (l1 - l2) of the major axis t.
    m2 = complex(sxx - syy, 2 * sxy)
    rho = abs(m2) / (sxx + syy)
    inertia4 = (m2 / abs(m2)) ** 2 if abs(m2) > 0 else 0j
    edges = np.roll(poly, -1, axis=0) - poly
    z = edges[:, 0] + 1j * edges[:, 1]
    lengths = np.abs(z)
    unit = np.divide(z, lengths, out=np.zeros_like(z), where=lengths > 0)
    edges4 = np.sum(lengths * unit**4) / max(lengths.sum(), 1e-300)
    weight = rho**2 / (rho**2 + isotropy_scale**2)
    theta = np.angle(weight * inertia4 + (1 - weight) * edges4) / 4  # box axes mod 90 deg
    e_u = np.array([np.cos(theta), np.sin(theta)])
    e_v = np.array([-e_u[1], e_u[0]])
    cov = np.array([[sxx, sxy], [sxy, syy]])
    var_u, var_v = e_u @ cov @ e_u, e_v @ cov @ e_v
    rbox = [centroid[0], centroid[1], np.sqrt(12 * var_u), np.sqrt(12 * var_v), np.degrees(theta)]
    return normalize_rbox(np.array(rbox))
