"""A Robotiq-style gripper on the UR5 flange: two parallel fingers with the 2F-140's stroke.

Which gripper, and why. The paper used a Robotiq 3-finger adaptive gripper. Its fingers are
underactuated three-phalanx linkages whose closed kinematic chains a URDF cannot express; in pybullet
each would need extra point constraints and many small contacts, which makes grasps slow and jittery
to simulate. For the grasps the trials make -- from above, closing across a cylinder or across a
box's shorter side -- the 3-finger's pinch mode acts on the object as two opposing pads do, so we
simulate a two-finger parallel gripper with the dimensions of Robotiq's 2F-140 (140 mm stroke, 1 kg,
grip force up to 125 N): a palm on the flange and two prismatic fingers with flat friction pads,
position-controlled with a force limit (which lets the fingers stop on the object like the real one).

Frames: the flange frame (``tool0``) has z along the approach direction; the fingers close along its
y axis. The tool centre point (TCP) is the midpoint between the fingertips; ``T_flange_tcp`` is a pure
translation along z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasp.ur5 import NULL_INERTIAL


@dataclass(frozen=True)
class Gripper:
    """Dimensions (m), masses (kg) and drive of the two-finger gripper."""

    stroke: float = 0.140          # largest opening between the pads
    palm_size: tuple[float, float, float] = (0.070, 0.170, 0.080)  # x, y (across the fingers), z (length)
    pad_size: tuple[float, float, float] = (0.025, 0.010, 0.065)   # width, thickness, length of a finger
    palm_mass: float = 0.9
    finger_mass: float = 0.05
    grip_force: float = 80.0       # N per finger
    finger_speed: float = 0.15     # m/s per finger
    pad_friction: float = 1.0

    @property
    def finger_length(self) -> float:
        return self.pad_size[2]

    @property
    def T_flange_tcp(self) -> np.ndarray:
        """The TCP (fingertip midpoint) in the flange frame."""
        T = np.eye(4)
        T[2, 3] = self.palm_size[2] + self.finger_length
        return T

    def finger_position(self, opening: float) -> float:
        """The finger joint position (each pad's distance from the centre) for a pad-to-pad ``opening``."""
        return float(np.clip(opening, 0.0, self.stroke)) / 2.0

    def urdf_fragment(self, parent: str = "tool0") -> str:
        """Links and joints of the gripper, attached to ``parent`` (the flange), for :func:`grasp.ur5.urdf`."""
        px, py, pz = self.palm_size
        wx, th, ln = self.pad_size

        def box(size, xyz, rgba):
            geom = (f'<origin xyz="{xyz[0]:.6g} {xyz[1]:.6g} {xyz[2]:.6g}"/>'
                    f'<geometry><box size="{size[0]:.6g} {size[1]:.6g} {size[2]:.6g}"/></geometry>')
            return (f'<visual>{geom}<material name="g{rgba}"><color rgba="{rgba}"/></material></visual>'
                    f"<collision>{geom}</collision>")

        def inertial(mass, size):
            ix = mass * (size[1] ** 2 + size[2] ** 2) / 12
            iy = mass * (size[0] ** 2 + size[2] ** 2) / 12
            iz = mass * (size[0] ** 2 + size[1] ** 2) / 12
            return (f'<inertial><mass value="{mass:.6g}"/>'
                    f'<inertia ixx="{ix:.6g}" iyy="{iy:.6g}" izz="{iz:.6g}" ixy="0" ixz="0" iyz="0"/></inertial>')

        parts = [f'<link name="gripper_palm">{inertial(self.palm_mass, self.palm_size)}'
                 f'{box(self.palm_size, (0, 0, pz / 2), "0.15 0.15 0.15 1")}</link>',
                 f'<joint name="gripper_mount" type="fixed"><parent link="{parent}"/>'
                 f'<child link="gripper_palm"/><origin xyz="0 0 0"/></joint>']
        for name, sign in (("left", 1.0), ("right", -1.0)):
            # Each pad's inner face sits at the joint position (distance from the centre line).
            parts.append(f'<link name="finger_{name}">{inertial(self.finger_mass, self.pad_size)}'
                         f'{box(self.pad_size, (0, sign * th / 2, ln / 2), "0.85 0.85 0.85 1")}</link>')
            parts.append(f'<joint name="finger_{name}" type="prismatic"><parent link="gripper_palm"/>'
                         f'<child link="finger_{name}"/><origin xyz="0 0 {pz:.6g}"/>'
                         f'<axis xyz="0 {sign:.0f} 0"/><limit lower="0" upper="{self.stroke / 2:.6g}" '
                         f'effort="{self.grip_force:.6g}" velocity="{self.finger_speed:.6g}"/></joint>')
        parts.append(f'<link name="tcp">{NULL_INERTIAL}</link>')
        parts.append(f'<joint name="tcp" type="fixed"><parent link="gripper_palm"/><child link="tcp"/>'
                     f'<origin xyz="0 0 {pz + ln:.6g}"/></joint>')
        return "\n".join(parts)
