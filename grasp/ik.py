"""Analytic inverse kinematics of the UR5 (closed form, up to eight solutions).

The derivation is the standard one for arms with three parallel middle axes (K. Hawkins, "Analytic
inverse kinematics for the Universal Robots UR-5/UR-10 arms", 2013): the wrist centre fixes the
shoulder pan (two ways), the flange position along the pan's normal fixes wrist 2 (two ways), the
flange orientation fixes wrist 3, and a planar two-link problem gives shoulder, elbow (two ways) and
wrist 1. Being closed form, each solution is exact to rounding; :func:`solve` picks the one that is
within the joint limits, keeps every joint above the table, and is nearest to a reference posture.
"""

from __future__ import annotations

import numpy as np

from grasp import ur5

_D1, _A2, _A3, _D4, _D5, _D6 = (ur5.DH_D[0], ur5.DH_A[1], ur5.DH_A[2], ur5.DH_D[3], ur5.DH_D[4],
                                ur5.DH_D[5])
#: Weights of the joint-space distance to the reference posture: moving the big joints costs more.
_JOINT_WEIGHTS = np.array([2.0, 2.0, 1.5, 1.0, 1.0, 0.5])


def _dh(i: int, q: float) -> np.ndarray:
    return ur5.dh_transform(q, ur5.DH_A[i], ur5.DH_D[i], ur5.DH_ALPHA[i])


def all_solutions(T_base_flange: np.ndarray) -> np.ndarray:
    """Every real closed-form solution (K, 6), K <= 8, angles in (-pi, pi]; empty when out of reach."""
    R, p = T_base_flange[:3, :3], T_base_flange[:3, 3]
    p05 = p - _D6 * R[:, 2]
    r = np.hypot(p05[0], p05[1])
    if r < abs(_D4):
        return np.zeros((0, 6))
    psi, phi = np.arctan2(p05[1], p05[0]), np.arccos(np.clip(_D4 / r, -1.0, 1.0))
    out = []
    for q1 in (psi + phi + np.pi / 2, psi - phi + np.pi / 2):
        s1, c1 = np.sin(q1), np.cos(q1)
        c5 = (p[0] * s1 - p[1] * c1 - _D4) / _D6
        if abs(c5) > 1.0 + 1e-9:
            continue
        for q5 in (np.arccos(np.clip(c5, -1, 1)), -np.arccos(np.clip(c5, -1, 1))):
            s5 = np.sin(q5)
            if abs(s5) < 1e-9:  # wrist singularity: wrist 3 is free; keep it at zero
                q6 = 0.0
            else:
                q6 = np.arctan2((-R[0, 1] * s1 + R[1, 1] * c1) / s5, (R[0, 0] * s1 - R[1, 0] * c1) / s5)
            T14 = np.linalg.inv(_dh(0, q1)) @ T_base_flange @ np.linalg.inv(_dh(4, q5) @ _dh(5, q6))
            # Joints 2 and 3 form a planar two-link arm in the xy-plane of frame 1.
            x, y = T14[0, 3], T14[1, 3]
            c3 = (x * x + y * y - _A2**2 - _A3**2) / (2 * _A2 * _A3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            for q3 in (np.arccos(np.clip(c3, -1, 1)), -np.arccos(np.clip(c3, -1, 1))):
                q2 = np.arctan2(y, x) - np.arctan2(_A3 * np.sin(q3), _A2 + _A3 * np.cos(q3))
                T34 = np.linalg.inv(_dh(1, q2) @ _dh(2, q3)) @ T14
                q4 = np.arctan2(T34[1, 0], T34[0, 0])
                out.append([q1, q2, q3, q4, q5, q6])
    if not out:
        return np.zeros((0, 6))
    return np.angle(np.exp(1j * np.array(out)))  # wrap to (-pi, pi]


def _nearest_turn(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray | None:
    """Shift each angle by whole turns to lie nearest ``q_ref`` within the limits (None if impossible)."""
    q = q + 2 * np.pi * np.round((q_ref - q) / (2 * np.pi))
    for _ in range(2):  # at most one more turn is needed to come back inside the limits
        q = np.where(q > ur5.Q_UPPER, q - 2 * np.pi, q)
        q = np.where(q < ur5.Q_LOWER, q + 2 * np.pi, q)
    return q if ur5.within_limits(q) else None


def solve(T_base_flange: np.ndarray, q_ref: np.ndarray, min_joint_height: float = 0.03,
          T_world_base: np.ndarray | None = None) -> np.ndarray | None:
    """The solution for ``T_base_flange`` nearest ``q_ref`` (weighted), or None when none is usable.

    Usable: within the joint limits and with joints 2..6 and the flange at least
    ``min_joint_height`` above the table plane z = 0 of the world (``T_world_base``, default identity).
    """
    T_world_base = np.eye(4) if T_world_base is None else T_world_base
    candidates = [q for q in (_nearest_turn(q, q_ref) for q in all_solutions(T_base_flange)) if q is not None]
    for q in sorted(candidates, key=lambda q: float(np.sum(_JOINT_WEIGHTS * np.abs(q - q_ref)))):
        heights = (T_world_base[:3, :3] @ ur5.joint_origins(q).T).T[:, 2] + T_world_base[2, 3]
        if np.all(heights[2:] >= min_joint_height):
            return q
    return None


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation (rad) difference of two poses."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    cos = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dp, float(np.arccos(np.clip(cos, -1.0, 1.0)))
