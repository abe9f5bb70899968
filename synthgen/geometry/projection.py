"""Pinhole projection of points, planes, circles and spheres to pixels, in closed form.

Every function uses the camera convention of :mod:`synthgen.geometry` (OpenCV: +z forward, pixel
centres at integers). Conics come back normalised as in :mod:`synthgen.geometry.ellipse`.
"""

from __future__ import annotations

import numpy as np

from synthgen.geometry.ellipse import normalize_conic


def _rigid(T, name):
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 rigid transform, got shape {T.shape}")
    return T


def project_points(K, T_cam_world, pts_world):
    """Pixels ``uv_px (N, 2)`` of world points ``(N, 3)``; points must lie in front (``z_cam > 0``)."""
    T = _rigid(T_cam_world, "T_cam_world")
    pts_cam = np.asarray(pts_world, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    uvw = pts_cam @ np.asarray(K, dtype=np.float64).T
    return uvw[..., :2] / uvw[..., 2:3]


def pixel_rays(K, T_world_cam, uv_px):
    """World-frame rays ``(N, 3)`` through pixels ``uv_px (N, 2)``, scaled so their camera z is 1."""
    T = _rigid(T_world_cam, "T_world_cam")
    uv = np.atleast_2d(np.asarray(uv_px, dtype=np.float64))
    rays_cam = np.linalg.solve(np.asarray(K, dtype=np.float64), np.vstack([uv.T, np.ones(len(uv))]))
    return (T[:3, :3] @ rays_cam).T


def deproject_points(K, T_world_cam, uv_px, depth_m):
    """World points ``(N, 3)`` seen at pixels ``uv_px (N, 2)`` with depths ``depth_m (N,)`` along the
    optical axis (the inverse of :func:`project_points` given registered depth)."""
    z = np.asarray(depth_m, dtype=np.float64).reshape(-1, 1)
    return pixel_rays(K, T_world_cam, uv_px) * z + np.asarray(T_world_cam, dtype=np.float64)[:3, 3]


def ray_plane_points(K, T_world_cam, uv_px, plane_z_world, normal_world=(0.0, 0.0, 1.0)):
    """World points ``(N, 3)`` where the rays through ``uv_px`` meet a plane: the one through
    ``(0, 0, plane_z_world)`` with normal ``normal_world`` -- by default the horizontal ``z = plane_z_world``."""
    rays_world = pixel_rays(K, T_world_cam, uv_px)
    origin = np.asarray(T_world_cam, dtype=np.float64)[:3, 3]
    n = np.asarray(normal_world, dtype=np.float64)
    t = (n[2] * plane_z_world - origin @ n) / (rays_world @ n)[:, None]
    return origin + rays_world * t


def plane_homography(K, T_cam_plane):
    """``H (3, 3)`` taking ``(x, y, 1)`` on the plane ``z = 0`` of frame "plane" to homogeneous pixels.

    A point ``(x, y, 0)`` of the plane is ``x r1 + y r2 + t`` in the camera, hence ``H = K [r1 r2 t]``.
    """
    T = _rigid(T_cam_plane, "T_cam_plane")
    return np.asarray(K, dtype=np.float64) @ T[:3, [0, 1, 3]]


def circle_frame(centre, normal):
    """``T_obj_plane``: a frame whose ``z = 0`` plane holds the circle, origin at its centre, +z = normal."""
    normal = np.asarray(normal, dtype=np.float64)
    z = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, centre
    return T


def project_circle(K, T_cam_obj, centre_obj, normal_obj, radius):
    """Image conic ``C (3, 3)`` of a 3D circle given in frame "obj" (centre, normal, radius in metres).

    In its own plane the circle is ``x^2 + y^2 = r^2``, the conic ``C_plane = diag(1, 1, -r^2)``; the
    plane-to-image homography ``H`` maps it to ``C = H^-T C_plane H^-1``. The ellipse's centre is not
    the image of the circle's centre (that is the pole of the plane's vanishing line). Raises
    ``ValueError`` when the circle's plane passes through the camera centre (seen edge-on). A circle
    partly behind the camera gives a hyperbola, which :func:`conic_to_ellipse` rejects.
    """
    T_cam_plane = _rigid(T_cam_obj, "T_cam_obj") @ circle_frame(centre_obj, normal_obj)
    H = plane_homography(K, T_cam_plane)
    # Plane through the camera centre <=> camera lies in it: |n . (C_cam)| = |z_axis . t| ~ 0.
    if abs(T_cam_plane[:3, 2] @ T_cam_plane[:3, 3]) <= 1e-12 * max(1.0, np.linalg.norm(T_cam_plane[:3, 3])):
        raise ValueError("the circle's plane passes through the camera centre: it projects to a line")
    H_inv = np.linalg.inv(H)
    return normalize_conic(H_inv.T @ np.diag([1.0, 1.0, -float(radius) ** 2]) @ H_inv)


def project_sphere(K, centre_cam, radius):
    """Image conic ``C (3, 3)`` of a sphere's outline: the cone of rays tangent to it.

    A ray ``d`` from the camera centre touches the sphere (centre ``c``, radius ``r``) when
    ``(d . c)^2 = |d|^2 (|c|^2 - r^2)``: the cone ``Q = (|c|^2 - r^2) I - c c^T`` (negative inside).
    With ``d = K^-1 x`` the outline is ``C = K^-T Q K^-1``. It is an ellipse when the sphere is wholly
    in front of the camera (``z_c > r``). Raises ``ValueError`` when the camera is inside the sphere.
    """
    c = np.asarray(centre_cam, dtype=np.float64)
    if c @ c <= float(radius) ** 2:
        raise ValueError("the camera is inside the sphere: it has no outline")
    Q = (c @ c - float(radius) ** 2) * np.eye(3) - np.outer(c, c)
    K_inv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    return normalize_conic(K_inv.T @ Q @ K_inv)
