"""The UR5 arm from its published kinematics: DH table, joint limits, link masses, and a URDF built from them.

The numbers are Universal Robots' published UR5 values (DH parameters of the "Universal Robots DH
parameters" table; masses and torque/velocity limits of the UR5 user manual / ``ur_description``).
Frames follow the DH convention: ``T_{i-1,i} = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; frame 0 is the base
(z up) and frame 6 the tool flange (z out of the flange). The URDF places joint i at the end of DH row
i-1, so pybullet's forward kinematics and :func:`forward_kinematics` describe the same arm.

Link shapes are plain cylinders: a housing around each joint axis and a tube along each link's
offset. They collide with the world (the table, objects); the arm's self-collisions are not simulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: DH parameters per joint: ``a`` (m), ``d`` (m), ``alpha`` (rad).
DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
#: Joint limits (rad): +-360 deg on every joint, the elbow +-180 deg (its cable-safe range).
Q_LOWER = np.array([-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi])
Q_UPPER = -Q_LOWER
VELOCITY_LIMIT = np.array([3.15, 3.15, 3.15, 3.2, 3.2, 3.2])  # rad/s
TORQUE_LIMIT = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])  # N m
BASE_MASS = 4.0  # kg
LINK_MASS = np.array([3.7, 8.393, 2.275, 1.219, 1.219, 0.1879])  # kg, links 1..6

#: Cylinder radii of the joint housings and the link tubes (m), links 1..6.
_HOUSING_RADIUS = np.array([0.060, 0.060, 0.050, 0.045, 0.045, 0.045])
_HOUSING_LENGTH = np.array([0.12, 0.14, 0.11, 0.09, 0.09, 0.07])
_TUBE_RADIUS = np.array([0.055, 0.045, 0.038, 0.040, 0.040, 0.040])


#: A frame-only link still needs an inertial in pybullet (else it is given 1 kg).
NULL_INERTIAL = ('<inertial><mass value="1e-4"/>'
                 '<inertia ixx="1e-9" iyy="1e-9" izz="1e-9" ixy="0" ixz="0" iyz="0"/></inertial>')


def dh_transform(q: float, a: float, d: float, alpha: float) -> np.ndarray:
    """The DH step ``Rz(q) Tz(d) Tx(a) Rx(alpha)`` as a 4x4 transform."""
    cq, sq, ca, sa = np.cos(q), np.sin(q), np.cos(alpha), np.sin(alpha)
    return np.array([[cq, -sq * ca, sq * sa, a * cq],
                     [sq, cq * ca, -cq * sa, a * sq],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """``T_base_flange`` (4x4) for joint angles ``q`` (6,), by the DH product."""
    T = np.eye(4)
    for i in range(6):
        T = T @ dh_transform(q[i], DH_A[i], DH_D[i], DH_ALPHA[i])
    return T


def joint_origins(q: np.ndarray) -> np.ndarray:
    """Positions (7, 3) of DH frames 0..6 in the base frame: where each joint and the flange are."""
    T = np.eye(4)
    out = [T[:3, 3].copy()]
    for i in range(6):
        T = T @ dh_transform(q[i], DH_A[i], DH_D[i], DH_ALPHA[i])
        out.append(T[:3, 3].copy())
    return np.array(out)


def link_capsules(q: np.ndarray, links=range(6)) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The collision cylinders of ``links`` (0-based: 3 is link4, wrist 1) at joint angles ``q``, each as a
    capsule (start (3,), end (3,), radius) in the base frame: the URDF's shapes (:func:`_link_cylinders`), with
    their ends rounded. Link ``i + 1`` has the frame of DH row ``i`` before its offsets: rows ``0..i-1``, then
    ``Rz(q_i)``."""
    out, T = [], np.eye(4)
    for i in range(max(links) + 1):
        frame = T @ dh_transform(q[i], 0.0, 0.0, 0.0)
        if i in links:
            for c in _link_cylinders(i):
                axis = np.array([np.sin(c.rpy[1]), 0.0, np.cos(c.rpy[1])])  # z pitched about y (rpy = 0, p, 0)
                p0, p1 = (frame[:3, :3] @ (np.asarray(c.xyz) + s * axis * c.length / 2) + frame[:3, 3] for s in (-1, 1))
                out.append((p0, p1, c.radius))
        T = T @ dh_transform(q[i], DH_A[i], DH_D[i], DH_ALPHA[i])
    return out


def within_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= Q_LOWER - 1e-9) and np.all(q <= Q_UPPER + 1e-9))


@dataclass(frozen=True)
class _Cylinder:
    radius: float
    length: float
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def _cylinder_inertia(mass: float, c: _Cylinder) -> str:
    ixx = mass * (3 * c.radius**2 + c.length**2) / 12.0
    izz = mass * c.radius**2 / 2.0
    return (f'<inertial><origin xyz="{_fmt(c.xyz)}" rpy="{_fmt(c.rpy)}"/><mass value="{mass:.6g}"/>'
            f'<inertia ixx="{ixx:.6g}" iyy="{ixx:.6g}" izz="{izz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>')


def _shapes_xml(cylinders: list[_Cylinder], rgba: str) -> str:
    parts = []
    for c in cylinders:
        geom = (f'<origin xyz="{_fmt(c.xyz)}" rpy="{_fmt(c.rpy)}"/>'
                f'<geometry><cylinder radius="{c.radius:.6g}" length="{c.length:.6g}"/></geometry>')
        parts.append(f'<visual>{geom}<material name="ur"><color rgba="{rgba}"/></material></visual>')
        parts.append(f"<collision>{geom}</collision>")
    return "".join(parts)


def _link_cylinders(i: int) -> list[_Cylinder]:
    """Housing around joint i's axis (the link frame's z) and a tube along the link offset (a_i, 0, d_i)."""
    shapes = [_Cylinder(_HOUSING_RADIUS[i], _HOUSING_LENGTH[i], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))]
    a, d = DH_A[i], DH_D[i]
    length = float(np.hypot(a, d))
    if length > 0.0:
        # A URDF cylinder lies along z; pitch it onto the direction (a, 0, d).
        pitch = float(np.arctan2(a, d))
        shapes.append(_Cylinder(_TUBE_RADIUS[i], length, (a / 2, 0.0, d / 2), (0.0, pitch, 0.0)))
    return shapes


def urdf(tool_xml: str = "", name: str = "ur5") -> str:
    """The UR5 as a URDF string: ``base_link``, ``link1..link6``, a fixed ``tool0`` flange frame.

    ``tool_xml`` (links and joints whose root joint names ``tool0`` as parent) is appended: the gripper.
    """
    base = _Cylinder(0.075, 0.02, (0.0, 0.0, 0.01), (0.0, 0.0, 0.0))
    parts = [f'<?xml version="1.0"?><robot name="{name}">',
             f'<link name="base_link">{_cylinder_inertia(BASE_MASS, base)}'
             f'{_shapes_xml([base], "0.3 0.3 0.32 1")}</link>']
    parent = "base_link"
    for i in range(6):
        shapes = _link_cylinders(i)
        colour = "0.55 0.6 0.65 1" if i % 2 else "0.25 0.45 0.7 1"
        parts.append(f'<link name="link{i + 1}">{_cylinder_inertia(LINK_MASS[i], shapes[-1])}'
                     f"{_shapes_xml(shapes, colour)}</link>")
        # Joint i+1 sits at the end of DH row i-1: Tz(d) Tx(a) Rx(alpha) = xyz (a, 0, d), rpy (alpha, 0, 0).
        xyz = (DH_A[i - 1], 0.0, DH_D[i - 1]) if i else (0.0, 0.0, 0.0)
        rpy = (DH_ALPHA[i - 1], 0.0, 0.0) if i else (0.0, 0.0, 0.0)
        parts.append(f'<joint name="{JOINT_NAMES[i]}" type="revolute"><parent link="{parent}"/>'
                     f'<child link="link{i + 1}"/><origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
                     f'<axis xyz="0 0 1"/><limit lower="{Q_LOWER[i]:.9g}" upper="{Q_UPPER[i]:.9g}" '
                     f'effort="{TORQUE_LIMIT[i]:.6g}" velocity="{VELOCITY_LIMIT[i]:.6g}"/>'
                     f'<dynamics damping="0.5" friction="0"/></joint>')
        parent = f"link{i + 1}"
    parts.append(f'<link name="tool0">{NULL_INERTIAL}</link>')
    parts.append(f'<joint name="flange" type="fixed"><parent link="link6"/><child link="tool0"/>'
                 f'<origin xyz="0 0 {DH_D[5]:.9g}" rpy="0 0 0"/></joint>')
    parts.append(tool_xml)
    parts.append("</robot>")
    return "\n".join(parts)
