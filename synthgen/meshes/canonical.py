"""The canonical mesh frame of a fitted primitive, and its resting poses on a table.

Conventions (see :mod:`synthgen.meshes.primitive`): +z along the primitive's axis (a box's shortest
edge, so its largest face rests on the table), origin at the centre of the base, a box's +x along
its longest horizontal edge. Where the fit leaves a sign free, the axis keeps the direction closest
to the source's own axes (a scan stored z-up stays z-up).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from synthgen.meshes.fitting import Fit
from synthgen.meshes.primitive import primitive_size


def _toward(axis: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``axis`` or ``-axis``, whichever points along ``reference`` (ties broken by +y, then +x)."""
    for ref in (reference, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])):
        d = float(axis @ ref)
        if abs(d) > 1e-9:
            return axis if d > 0 else -axis
    return axis


def canonical_frame(fit: Fit) -> tuple[np.ndarray, dict]:
    """``T_src_mesh`` (4x4: canonical mesh frame -> source frame, metres) and the dimensions record."""
    ez, ex = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    if fit.kind == "sphere":
        R = np.eye(3)
        radius = float(fit.size[0])
        dims = {"radius": radius}
        base = fit.centre_src - radius * ez
    elif fit.kind == "cylinder":
        z = _toward(fit.R_src_prim[:, 2], ez)
        x = ex - (ex @ z) * z
        if np.linalg.norm(x) < 1e-6:
            x = np.array([0.0, 1.0, 0.0]) - z[1] * z
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z], axis=1)
        radius, height = (float(v) for v in fit.size)
        dims = {"radius": radius, "height": height}
        base = fit.centre_src - z * height / 2
    elif fit.kind == "box":
        order = np.argsort(fit.size)  # ascending: shortest edge is vertical, longest is x
        k_z, k_y, k_x = order
        z = _toward(fit.R_src_prim[:, k_z], ez)
        x = _toward(fit.R_src_prim[:, k_x], ex)
        R = np.stack([x, np.cross(z, x), z], axis=1)
        extents = [float(fit.size[k]) for k in (k_x, k_y, k_z)]
        dims = {"extents": extents}
        base = fit.centre_src - z * extents[2] / 2
    else:
        raise ValueError(f"unknown primitive kind {fit.kind!r}")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, base
    return T, dims


# --- resting poses ---

def _rotation(axis: int, degrees: float) -> np.ndarray:
    return Rotation.from_rotvec(np.eye(3)[axis] * np.radians(degrees)).as_matrix()


def _resting(R: np.ndarray, corners_mesh: np.ndarray) -> np.ndarray:
    """``T_rest_mesh`` for rotation ``R``: the rotated bounding box sits on z = 0, centred on the origin."""
    rotated = corners_mesh @ R.T
    t = -np.array([rotated[:, 0].min() + rotated[:, 0].max(), rotated[:, 1].min() + rotated[:, 1].max(),
                   2 * rotated[:, 2].min()]) / 2
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _face_solid_angle(a: float, b: float, c: float) -> float:
    """Solid angle of a 2a x 2b rectangle seen from a point at distance c above its centre."""
    return 4.0 * np.arcsin(a * b / np.sqrt((a * a + c * c) * (b * b + c * c)))


def stable_poses(kind: str, dimensions: dict) -> list[dict]:
    """Resting poses (see the schema) with drop probabilities; the canonical pose (identity) first."""
    size = primitive_size(kind, dimensions)
    half = size / 2
    corners = np.array([[sx, sy, 0.0] for sx in (-1, 1) for sy in (-1, 1)]) * [half[0], half[1], 0]
    corners = np.vstack([corners, corners + [0, 0, size[2]]])
    if kind == "sphere":
        poses = [(np.eye(3), 1.0)]
    elif kind == "cylinder":
        r, c = dimensions["radius"], dimensions["height"] / 2
        cap = 2 * np.pi * (1 - c / np.hypot(c, r)) / (4 * np.pi)
        poses = [(np.eye(3), cap), (_rotation(0, 180), cap), (_rotation(0, 90), 1 - 2 * cap)]
    else:
        a, b, c = half
        pz, px, py = (_face_solid_angle(u, v, w) / (4 * np.pi) for u, v, w in ((a, b, c), (b, c, a), (c, a, b)))
        # Rotations that bring each face down: -z (canonical), +z, +x, -x, +y, -y.
        poses = [(np.eye(3), pz), (_rotation(0, 180), pz), (_rotation(1, 90), px), (_rotation(1, -90), px),
                 (_rotation(0, -90), py), (_rotation(0, 90), py)]
        poses = poses[:1] + sorted(poses[1:], key=lambda pose: -pose[1])
    return [{"T_rest_mesh": np.round(_resting(R, corners), 9).tolist(), "probability": round(float(p), 6)}
            for R, p in poses]
