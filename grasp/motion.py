"""Arm and gripper motions in the simulated cell, watched for contacts.

Each motion streams joint targets to the arm's position servos every simulation step: joint-space
moves follow a cosine velocity profile, straight-line tool moves are solved by IK at every step (so
the TCP follows the line), and the gripper closes until its fingers stop on the object. Every contact
of the arm or gripper with a body other than the one allowed is recorded, so a trial can call it a
collision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from grasp.cell import Cell

JOINT_SPEED = 2.0      # rad/s peak of the fastest joint in a joint move (the UR5 allows 3.15)
TOOL_SPEED = 0.25      # m/s peak of straight-line tool moves
SETTLE_S = 0.06        # holding time after a move
IK_EVERY = 6           # straight-line moves solve IK every this many steps (40 Hz) and interpolate


@dataclass
class ContactLog:
    """Unwanted contacts seen during motions: (phase, what touched, other body), the first time each.

    The gripper may touch the ``allowed`` body (the target); once an object is ``carried``, its own
    contacts with other objects count too (a carried box striking a can is a collision) -- except while
    it is lifted straight up out of a pile, where it slides along the neighbours it touched as it stood.
    """

    allowed: set[int] = field(default_factory=set)
    carried: int | None = None
    events: list[tuple[str, str, int]] = field(default_factory=list)

    def _add(self, phase: str, part: str, body: int) -> None:
        if (phase, part, body) not in self.events:
            self.events.append((phase, part, body))

    def record(self, cell: Cell, phase: str) -> None:
        for link, body in cell.robot_contacts():
            if not (body in self.allowed and link in cell.gripper_links):
                self._add(phase, cell.link_name(link), body)
        if self.carried is not None and phase != "lift":
            for body in cell.contacts_of(self.carried):
                if body in cell.placed or body in cell.distractors:
                    self._add(phase, "carried object", body)

    def collided(self) -> bool:
        return bool(self.events)

    def describe(self, cell: Cell) -> str:
        """The first unwanted contact in words, e.g. "link5 touched chip_tube during descend"."""
        if not self.events:
            return ""
        phase, part, body = self.events[0]
        if body == cell.table:
            other = "the table"
        elif body in cell.placed:
            other = cell.placed[body].obj.name
        else:
            other = f"the {cell.distractors[body].name} (a distractor)" if body in cell.distractors else f"body {body}"
        return f"{part} touched {other} during {phase}"


def _smooth(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cosine profile s(t) in [0, 1] and ds/dstep over n steps."""
    t = np.arange(1, n + 1) / n
    return (1 - np.cos(np.pi * t)) / 2, np.pi / (2 * n) * np.sin(np.pi * t)


def move_joints(cell: Cell, q_goal: np.ndarray, log: ContactLog, phase: str, speed: float = JOINT_SPEED) -> None:
    """Joint-space move from the current posture to ``q_goal``."""
    q0 = cell.arm_q()
    duration = max(0.3, float(np.max(np.abs(q_goal - q0))) * np.pi / 2 / speed)  # peak speed = speed
    n = max(1, int(round(duration / cell.time_step)))
    s, ds = _smooth(n)
    for k in range(n):
        cell.command_arm(q0 + s[k] * (q_goal - q0), ds[k] * (q_goal - q0) / cell.time_step)
        cell.step()
        log.record(cell, phase)
    _hold(cell, q_goal, log, phase)


def tcp_path(cell: Cell, q_from: np.ndarray, q_to: np.ndarray, n: int = 16) -> np.ndarray:
    """The TCP's positions (n, 3) along :func:`move_joints` from ``q_from`` to ``q_to``, ends included: a
    joint-space move sweeps an arc around the robot's base, not a straight line."""
    return np.array([cell.tcp_fk(q_from + t * (q_to - q_from))[:3, 3] for t in np.linspace(0.0, 1.0, n)])


def move_linear(cell: Cell, T_goal: np.ndarray, log: ContactLog, phase: str, speed: float = TOOL_SPEED) -> bool:
    """Straight-line TCP move (constant orientation) to ``T_goal``; False if IK fails on the way.

    IK is solved at knots ``IK_EVERY`` steps apart; between knots the joint targets are interpolated
    linearly (the TCP leaves the line by well under a millimetre at these speeds).
    """
    q_prev = cell.arm_q()
    p0, p1 = cell.tcp_fk(q_prev)[:3, 3], T_goal[:3, 3]
    duration = max(0.2, float(np.linalg.norm(p1 - p0)) * np.pi / 2 / speed)
    knots = max(1, int(round(duration / cell.time_step / IK_EVERY)))
    s, _ = _smooth(knots)
    T = T_goal.copy()
    for k in range(knots):
        T[:3, 3] = p0 + s[k] * (p1 - p0)
        q_k = cell.solve_ik(T, q_prev)
        if q_k is None or np.max(np.abs(q_k - q_prev)) > 0.3:  # no solution, or a jump to another branch
            return False
        qd = (q_k - q_prev) / (IK_EVERY * cell.time_step)
        for j in range(1, IK_EVERY + 1):
            cell.command_arm(q_prev + (q_k - q_prev) * j / IK_EVERY, qd)
            cell.step()
            log.record(cell, phase)
        q_prev = q_k
    _hold(cell, q_prev, log, phase)
    return True


def _hold(cell: Cell, q: np.ndarray, log: ContactLog, phase: str) -> None:
    cell.command_arm(q, np.zeros(6))
    for _ in range(int(round(SETTLE_S / cell.time_step))):
        cell.step()
        log.record(cell, phase)


def close_gripper(cell: Cell, log: ContactLog, phase: str = "close", timeout_s: float = 1.0) -> float:
    """Close the fingers until they stop (on the object, or fully closed); return the final opening."""
    cell.command_gripper(0.0)
    last = cell.finger_opening()
    still = 0
    for k in range(int(round(timeout_s / cell.time_step))):
        cell.step()
        log.record(cell, phase)
        now = cell.finger_opening()
        still = still + 1 if abs(now - last) < 2e-5 else 0
        last = now
        if still >= 12 or now < 1e-3:
            break
    return last


def open_gripper(cell: Cell, opening: float, log: ContactLog, phase: str = "open", duration_s: float = 0.3) -> None:
    cell.command_gripper(opening)
    for _ in range(int(round(duration_s / cell.time_step))):
        cell.step()
        log.record(cell, phase)
