"""Grasp trials on the paper's protocol: look, plan, pre-grasp, descend, close, lift, carry to the handover pose.

Protocol (the paper's):

* single object -- 12 objects (6 cylinders, 6 boxes) x 10 random reachable placements, one attempt each;
* dense clutter -- 20 groups of 3-5 objects (6 cylinder-only, 6 box-only, 8 mixed) packed into a pile:
  touching, boxes stacked and leaning (:mod:`grasp.clutter`); picked in closed loop: the camera looks
  again after every pick, until the table is clear or ``n + 2`` attempts were made. A group succeeds
  when every object is delivered with no failed attempt. The planner takes the freest face first, then
  the tallest (the top of a stack), and keeps the fingers off what the depth shows around it.

Every trial stands in the realistic cell of its scenery (:mod:`grasp.scenery`): a captured or procedural
table top, 1-3 distractors, its own light.

An attempt fails as *not detected* (nothing seen), *unreachable* (no IK solution for the grasp, a
face wider than the gripper opens, or each grasp would hit a neighbour: the arm does not move),
*collision* (the arm or gripper touched the table, a distractor or an object other than the target; or
the carried object struck one on its way -- not while it is lifted straight out of a pile, sliding along
the neighbours it stood against), *slipped* (not held at the handover though the grasp pose was right)
or *pose error* (not held, and the estimated grasp pose was off by more than ``POSE_TOLERANCE_M`` /
``YAW_TOLERANCE_DEG``, or no depth was found on any seen face).

Every trial builds its world afresh from its own generator alone (single: ``[seed, object, placement]``;
clutter: ``[seed, 1, group]``), so a trial repeats exactly and a killed run resumes where it stopped.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from grasp import motion
from grasp.camera import CellLighting, look_at, render
from grasp.cell import HOME_Q, Cell, SimObject, face_extent, top_down_tcp, top_face
from grasp.clutter import dense_layout, yawed
from grasp.scenery import DISTRACTORS_PER_TRIAL, Scenery
from grasp.grasp_pose import (ENOUGH_CLEARANCE, MIN_CLEARANCE, GraspPlan, HeightMap, distinct_faces, locate_face,
                              median_depth, plan_grasp)
from grasp.perception import Seen, capture_stream, face_outline_px, group_detections, oracle_labels, same_place
from synthgen.errors import UserError
from synthgen.geometry import angle_diff_deg, convex_overlap, ellipse_to_polygon, project_points
from synthgen.scene import Camera

FAILURE_REASONS = ("not detected", "unreachable", "collision", "slipped", "pose error")
POSE_TOLERANCE_M = 0.015
YAW_TOLERANCE_DEG = 15.0
#: Where single objects are placed: polar band in front of the robot (m, rad about +x).
SINGLE_REGION = ((0.36, 0.62), (-0.55, 0.55))
MIN_TIPPING_DEG = 15.0   # poses that topple at a smaller tilt are left out (a box on its edge)
GLOSSY_CYLINDER_P = 0.5   # share of cylinders with a glossy (metal) lid
GLOSSY_BOX_P = 0.1        # share of boxes with a glossy (laminated) top


@dataclass
class Attempt:
    """One attempt: one row of ``trials.csv``."""

    protocol: str
    group: int                # single: the trial index; clutter: the group index
    group_kind: str           # single: the object's kind; clutter: cylinder | box | mixed
    attempt: int              # attempt number within the group (single: always 0)
    object: str               # ground-truth object the grasp aimed at ("" if it aimed at nothing)
    success: bool
    reason: str               # one of FAILURE_REASONS, "" on success
    detail: str               # what went wrong, in words ("link5 touched chip_tube during descend")
    position_error_mm: float  # estimated vs true top-face centre (NaN if no grasp was planned)
    yaw_error_deg: float      # closing direction vs the true shorter side (boxes only, else NaN)
    grasp_x_m: float          # planned grasp centre, world (NaN if none)
    grasp_y_m: float
    n_seen: int               # faces perceived in this look
    sim_s: float              # simulated seconds of this attempt
    wall_s: float

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class Recorder:
    """Images of each attempt (for a failure strip): the top camera's look, then side views of the phases."""

    side_camera: Camera | None
    looks: dict[int, tuple[np.ndarray, list[Seen]]] = field(default_factory=dict)
    frames: dict[int, list[tuple[str, np.ndarray]]] = field(default_factory=dict)
    current: int = 0

    def start(self, attempt: int) -> None:
        self.current = attempt
        self.frames[attempt] = []

    def top(self, bgr: np.ndarray, seen: list[Seen]) -> None:
        """The first frame of the look and what was seen in it (drawn only if a strip is written)."""
        if self.side_camera is not None:
            self.looks[self.current] = (bgr, seen)

    def side(self, cell: Cell, phase: str) -> None:
        if self.side_camera is not None:
            image = render(cell.client, self.side_camera, cell.lighting).rgb[..., ::-1].copy()
            self.frames.setdefault(self.current, []).append((phase, image))


def side_camera(width: int = 256, height: int = 192) -> Camera:
    """A small camera watching the arm and the table from the front left (for failure strips)."""
    from synthgen.render.camera import make_camera

    return make_camera("custom", width=width, height=height, fx=0.8 * width).posed(
        look_at(eye_world=(1.15, -0.75, 0.65), target_world=(0.40, -0.05, 0.08)))


# --------------------------------------------------------------------------------------------------
# Placement


def tipping_angle_deg(primitive, T_rest_mesh: np.ndarray) -> float:
    """How far (deg) the object must tilt on its footprint before it falls over, in a resting pose."""
    extent = np.abs(T_rest_mesh[:3, :3]) @ primitive.size_m  # bounding box in the rest frame
    return float(np.degrees(np.arctan2(min(extent[0], extent[1]), extent[2])))


def rest_poses(primitive, stroke: float) -> list[tuple[np.ndarray, float]]:
    """A primitive's resting poses worth a trial, with probabilities: the gripper can close across the top
    face, and the pose is steady (tips over only past ``MIN_TIPPING_DEG``)."""
    out = []
    for pose in primitive.stable_poses:
        T = np.asarray(pose["T_rest_mesh"], float)
        face = top_face(primitive, T)
        if face is None or face_extent(face)[1] > stroke - 0.03 or tipping_angle_deg(primitive, T) < MIN_TIPPING_DEG:
            continue
        out.append((T, float(pose["probability"])))
    if primitive.kind == "cylinder":
        out = out[:1]  # upright: a lying cylinder shows no top ellipse to grasp by
    return out


def graspable(primitive, stroke: float) -> bool:
    """Some steady resting pose of the primitive has a top face the gripper closes across."""
    return bool(rest_poses(primitive, stroke))


def select_objects(objects: list[SimObject], stroke: float) -> tuple[list[SimObject], list[str]]:
    """The objects the gripper can take (by name), and a note for each one it cannot."""
    usable, notes = [], []
    for obj in sorted(objects, key=lambda o: o.name):
        if graspable(obj.primitive, stroke):
            usable.append(obj)
        else:
            notes.append(f"{obj.name} ({obj.kind}): no steady resting pose (tipping past "
                         f"{MIN_TIPPING_DEG:.0f} deg) has a top face the {stroke * 1000:.0f} mm stroke can close across")
    return usable, notes


def protocol_objects(library: Path, stroke: float) -> tuple[list[SimObject], list[str]]:
    """The library's objects the gripper can take (by name) and a note on each one left out.

    A UserError when no cylinder or no box is left: the protocol needs both.
    """
    from grasp.cell import library_objects

    objects, notes = select_objects(library_objects(library), stroke)
    if not any(o.kind == "cylinder" for o in objects) or not any(o.kind == "box" for o in objects):
        raise UserError(f"mesh library {library} needs at least one graspable cylinder and one box "
                        f"(found {', '.join(o.name for o in objects) or 'none'}); build it with "
                        "`synthgen meshes demo` or add scans with `synthgen meshes add`")
    return objects, notes


def _reachable(cell: Cell, top_world: np.ndarray) -> bool:
    """Some top-down grasp of a face centred at ``top_world`` has IK solutions."""
    for yaw in np.linspace(0, np.pi, 4, endpoint=False):
        T = top_down_tcp(top_world - [0, 0, min(0.03, top_world[2] / 2)], yaw)
        pre = T.copy()
        pre[2, 3] += 0.12
        q = cell.solve_ik(pre, HOME_Q)
        if q is not None and cell.solve_ik(T, q) is not None:
            return True
    return False


def _in_view(cell: Cell, face: dict, T_world_obj: np.ndarray, margin_px: float = 12.0) -> bool:
    """The face's image outline lies inside the camera's image, ``margin_px`` from the border."""
    outline = face_outline_px(cell, face, T_world_obj)[2]
    W, H = cell.camera.width, cell.camera.height
    return bool(outline.min() >= margin_px and outline[:, 0].max() <= W - 1 - margin_px
                and outline[:, 1].max() <= H - 1 - margin_px)


def single_layout(cell: Cell, obj: SimObject, rng: np.random.Generator, tries: int = 300) -> np.ndarray:
    """``T_world_obj`` for a single object: a resting pose, a yaw and a place in reach and in view."""
    options = rest_poses(obj.primitive, cell.gripper.stroke)
    p = np.array([w for _, w in options])
    T_rest = options[rng.choice(len(options), p=p / p.sum())][0]
    for _ in range(tries):
        (r0, r1), (a0, a1) = SINGLE_REGION
        r, a = rng.uniform(r0, r1), rng.uniform(a0, a1)
        T_world_obj = yawed(T_rest, rng.uniform(-np.pi, np.pi), r * np.array([np.cos(a), np.sin(a)]))
        if in_place(cell, obj, T_world_obj):
            return T_world_obj
    raise UserError(f"cannot place {obj.name} in reach of the arm and in view of the camera ({tries} places drawn): "
                    f"at {' x '.join(f'{v * 1000:.0f}' for v in obj.primitive.size_m)} mm it may be too large for "
                    "the cell's table; leave it out of the --library given to 'synthgen grasp eval'")


def in_place(cell: Cell, obj: SimObject, T_world_obj: np.ndarray) -> bool:
    """The object's top face is inside the camera's view and a top-down grasp of it has IK solutions."""
    face = top_face(obj.primitive, T_world_obj)
    if face is None:
        return False
    top = T_world_obj[:3, :3] @ np.asarray(face["centre"], float) + T_world_obj[:3, 3]
    return _in_view(cell, face, T_world_obj) and _reachable(cell, top)


def glossy(obj: SimObject, rng: np.random.Generator) -> bool:
    """Whether an object's top is glossy (metal lids, laminated boxes: depth holes), drawn from ``rng``."""
    return bool(rng.random() < (GLOSSY_CYLINDER_P if obj.kind == "cylinder" else GLOSSY_BOX_P))


def populate(cell: Cell, objects: list[SimObject], rng: np.random.Generator, clutter: bool,
             scenery: Scenery | None = None) -> list[int]:
    """Reset the cell, draw the light (and the table top and distractors of ``scenery``), place ``objects``
    -- one alone, or a dense group (:func:`grasp.clutter.dense_layout`) -- and let them settle.

    Returns their body ids.
    """
    cell.table_texture_bgr = scenery.table_texture(rng) if scenery is not None else None
    cell.reset()
    cell.lighting = CellLighting.sample(rng)
    if clutter:
        uids, cell.redrawn_piles = dense_layout(cell, objects, rng, lambda o, T: in_place(cell, o, T), glossy,
                                                lambda uids: clearable(cell, uids))
    else:
        cell.redrawn_piles = 0
        T = single_layout(cell, objects[0], rng)
        uids = [cell.add_object(objects[0], T, glossy=glossy(objects[0], rng))]
        cell.settle(0.3)
    if scenery is not None and scenery.distractors:
        place_distractors(cell, scenery, rng)
    return uids


def place_distractors(cell: Cell, scenery: Scenery, rng: np.random.Generator, tries: int = 100) -> None:
    """1-3 distractors in view beside the objects (their footprints apart by 2 cm), settled."""
    from grasp.clutter import footprint

    taken = [footprint(p.obj.primitive, cell.object_pose(uid)) for uid, p in cell.placed.items()]
    lo, hi = DISTRACTORS_PER_TRIAL
    for _ in range(int(rng.integers(lo, hi + 1))):
        d = scenery.distractors[int(rng.integers(len(scenery.distractors)))]
        for _ in range(tries):
            xy = np.array([0.5, 0.0]) + rng.uniform([-0.2, -0.3], [0.15, 0.3])
            circle = ellipse_to_polygon([*xy, 2 * (d.radius + 0.02), 2 * (d.radius + 0.02), 0.0], n=16)
            uv = project_points(cell.camera.K, cell.camera.T_cam_world, np.column_stack([circle, np.zeros(16)]))
            inside = (uv.min() >= 0 and uv[:, 0].max() < cell.camera.width and uv[:, 1].max() < cell.camera.height)
            if inside and not any(convex_overlap(circle, t) for t in taken):
                T = yawed(np.eye(4), rng.uniform(-np.pi, np.pi), xy, 0.002)
                cell.add_distractor(d, T, [*rng.uniform(0.1, 0.95, 3), 1.0])
                taken.append(circle)
                break
    cell.settle(0.5)


# --------------------------------------------------------------------------------------------------
# One attempt


def _true_top(cell: Cell, uid: int) -> tuple[np.ndarray, dict | None, np.ndarray]:
    """The true centre of the object's upward face (world), the face, and the object's pose; an object with no
    face up (a can lying on its side) gives the middle of its primitive, where a grasp of its side is aimed."""
    T = cell.object_pose(uid)
    obj = cell.placed[uid].obj
    face = top_face(obj.primitive, T)
    if face is None:
        return T[:3, :3] @ obj.centroid_obj + T[:3, 3], None, T
    return T[:3, :3] @ np.asarray(face["centre"], float) + T[:3, 3], face, T


def _aimed_at(cell: Cell, plan: GraspPlan) -> int | None:
    """The placed object whose true top centre is nearest the planned grasp centre (within 5 cm)."""
    best, best_d = None, 0.05
    for uid in cell.placed:
        d = float(np.linalg.norm(_true_top(cell, uid)[0][:2] - plan.face.centre_world[:2]))
        if d < best_d:
            best, best_d = uid, d
    return best


def _pose_errors(cell: Cell, plan: GraspPlan, uid: int | None) -> tuple[float, float]:
    if uid is None:
        return float("nan"), float("nan")
    top, face, T = _true_top(cell, uid)
    err_mm = 1000.0 * float(np.linalg.norm(top - plan.face.centre_world))
    if face is None or face["shape"] != "rectangle":
        return err_mm, float("nan")
    u, v = (T[:3, :3] @ np.asarray(e, float) for e in face["half_edges"])
    short = u if np.linalg.norm(u) < np.linalg.norm(v) else v
    true_yaw = np.degrees(np.arctan2(short[1], short[0]))
    period = 90.0 if abs(np.linalg.norm(u) - np.linalg.norm(v)) < 0.05 * max(np.linalg.norm(u), np.linalg.norm(v)) else 180.0
    return err_mm, abs(float(angle_diff_deg(np.degrees(plan.closing_yaw), true_yaw, period)))


def _held(cell: Cell, uid: int) -> bool:
    """The object hangs between the fingers, above the table."""
    T_tcp_obj = np.linalg.inv(cell.tcp_pose()) @ cell.object_pose(uid)
    centre = T_tcp_obj[:3, :3] @ cell.placed[uid].obj.centroid_obj + T_tcp_obj[:3, 3]
    obj_z = cell.object_pose(uid)[2, 3]
    return bool(np.hypot(centre[0], centre[1]) < 0.05 and obj_z > 0.05 and cell.finger_opening() > 0.005)


def _retreat(cell: Cell) -> None:
    """Open the hand, rise 10 cm and go home (contacts no longer matter)."""
    ignore = motion.ContactLog()
    motion.open_gripper(cell, cell.gripper.stroke, ignore)
    up = cell.tcp_pose()
    up[2, 3] += 0.10
    motion.move_linear(cell, up, ignore, "retreat")
    motion.move_joints(cell, HOME_Q, ignore, "retreat")


def _drop_lost(cell: Cell) -> None:
    """Objects that fell off the table leave the world."""
    for uid in [u for u in cell.placed if cell.object_pose(u)[2, 3] < -0.1]:
        cell.remove_object(uid)


def choose_key(plan: GraspPlan, failed_xy: list[np.ndarray]) -> tuple:
    """How much a plan is worth taking first: a face not failed at before, then the freest, then the tallest.

    Taking tall objects first keeps the palm and wrist above the shorter neighbours that remain; a box
    lying on another is taller than it, so the top of a stack goes first.
    """
    fresh = all(np.linalg.norm(plan.face.centre_world[:2] - xy) > 0.03 for xy in failed_xy)
    return fresh, min(plan.clearance, ENOUGH_CLEARANCE), plan.face.top_z, plan.face.seen.score


def moved(attempt: Attempt) -> bool:
    """Whether the arm moved in ``attempt``: a grasp was planned (a look that found no face with depth, or
    none with a reachable grasp, moves nothing and records no grasp centre)."""
    return attempt.grasp_x_m == attempt.grasp_x_m  # NaN when no grasp was planned


def failed_spots(attempts: list[Attempt]) -> list[np.ndarray]:
    """The planned grasp centres (world xy) of the failed attempts among ``attempts``: the next attempt of the
    same scene takes a face away from them first (:func:`choose_key`)."""
    return [np.array([a.grasp_x_m, a.grasp_y_m]) for a in attempts if not a.success and moved(a)]


def choose_plan(plans: list[GraspPlan], failed_xy: list[np.ndarray]) -> GraspPlan:
    """Which face to grasp first (:func:`choose_key`)."""
    return max(plans, key=lambda p: choose_key(p, failed_xy))


def clearable(cell: Cell, uids: list[int]) -> bool:
    """Whether the planner, seeing the pile exactly (oracle faces, noise-free depth), finds a grasp clear of
    every neighbour for one object after another until none is left -- each taken away (lifted out of the
    world) and the rest let settle. The world is restored afterwards."""
    c = cell.client
    state = c.saveState()
    try:
        for _ in range(len(uids)):
            frame = cell.capture()
            depths = (frame.depth_m,)
            median_m = median_depth(depths)
            faces = {}
            for uid, lab in oracle_labels(cell, frame).items():
                face = locate_face(cell.camera, Seen(lab.shape, lab.rbox, 1.0, 1), depths, median_m)
                if face is not None:
                    faces[uid] = face
            heights = HeightMap.from_depth(cell.camera, median_m)
            plans = {uid: plan_grasp(cell, f, heights) for uid, f in faces.items()}
            free = {uid: p for uid, p in plans.items() if not isinstance(p, str) and p.clearance >= MIN_CLEARANCE}
            if not free:
                return False
            taken = max(free, key=lambda u: choose_key(free[u], []))
            c.resetBasePositionAndOrientation(taken, [10.0 + taken, 10.0, 5.0], [0, 0, 0, 1])  # out of the way
            cell.settle(0.5)
        return True
    finally:
        c.restoreState(state)
        c.removeState(state)


@dataclass(frozen=True)
class Look:
    """What one look gives the planner: a colour frame (for the failure strip), the faces seen, the depth
    frames they are located in, and the faces found only below the detector's thresholds (guesses)."""

    colour_bgr: np.ndarray
    seen: list[Seen]
    depth_m: tuple[np.ndarray, ...]
    guesses: list[Seen] = field(default_factory=list)


def still_look(cell: Cell, perception, depth_noise: str, rng: np.random.Generator) -> Look:
    """The paper's look at a still scene: one view through the sensor 10 times, detections grouped by face;
    the faces found at lower scores only are the look's guesses (:data:`grasp.perception.GUESS_CONF`)."""
    stream = capture_stream(cell, depth_noise, rng, colour_frames=perception.colour_frames)
    frames = perception.detections(cell, stream)
    seen = group_detections([[d for d in dets if perception.confident(d)] for dets in frames])
    guesses = [g for g in group_detections(frames) if not any(same_place(g, s) for s in seen)]
    return Look(stream.colour_bgr[0], seen, stream.depth_m, guesses)


def plans_of(cell: Cell, seen: list[Seen], look: Look, median_m: np.ndarray, heights: HeightMap,
             refit: bool) -> tuple[list, list]:
    """(faces located in depth, their grasp plans or the reasons they have none) of the ``seen`` faces."""
    faces = distinct_faces([f for f in (locate_face(cell.camera, s, look.depth_m, median_m, refit) for s in seen)
                            if f is not None])
    return faces, [plan_grasp(cell, f, heights) for f in faces]


def attempt_pick(cell: Cell, perception, depth_noise: str, rng: np.random.Generator, recorder: Recorder,
                 protocol: str, group: int, group_kind: str, attempt: int,
                 failed_xy: list[np.ndarray] = (), look: Look | None = None) -> Attempt:
    """Look (or take ``look``, made by the caller), choose a face (:func:`choose_plan`), grasp it and carry it
    to the handover pose. When no confident face has a grasp, the look's best guess that has one, away from
    where a grasp failed, is taken (its row's detail says so): a can the detector scored just under its
    threshold, or the neighbour it missed that blocks the faces it saw."""
    wall0, steps0 = time.perf_counter(), cell.steps
    nan = float("nan")
    recorder.start(attempt)
    plan, target, errors, n_seen, guessed = None, "", (nan, nan), 0, False

    def row(success: bool, reason: str, detail: str = "") -> Attempt:
        xy = plan.face.centre_world[:2] if plan is not None else (nan, nan)
        if guessed:
            detail = "; ".join(filter(None, [detail, f"a guess, score {plan.face.seen.score:.2f}"]))
        return Attempt(protocol, group, group_kind, attempt, target, success, reason, detail, errors[0], errors[1],
                       float(xy[0]), float(xy[1]), n_seen, (cell.steps - steps0) * cell.time_step,
                       time.perf_counter() - wall0)

    look = still_look(cell, perception, depth_noise, rng) if look is None else look
    seen = look.seen
    n_seen = len(seen)
    recorder.top(look.colour_bgr, seen)
    faces, planned = [], []
    if seen or look.guesses:  # the median depth and the heights once, for every face
        median_m = median_depth(look.depth_m)
        heights = HeightMap.from_depth(cell.camera, median_m)
    if seen:
        faces, planned = plans_of(cell, seen, look, median_m, heights, perception.refit)
    plans = [p for p in planned if not isinstance(p, str)]
    if not plans and look.guesses:  # nothing confident to grasp: the best guess that has a grasp, if any,
        guess_plans = [p for p in plans_of(cell, look.guesses, look, median_m, heights, perception.refit)[1]
                       if not isinstance(p, str) and choose_key(p, list(failed_xy))[0]]  # where none failed
        if guess_plans:  # (weak evidence: a guess that failed, on a distractor say, is not tried again)
            plans = [max(guess_plans, key=lambda p: p.face.seen.score)]
            guessed = True
    if not plans:
        if not seen:
            return row(False, "not detected")
        if not faces:
            return row(False, "pose error", "no valid depth on any seen face")
        return row(False, "unreachable", "every seen face's grasp would hit a neighbour or hold too little of it"
                   if "blocked" in planned else "no face has a grasp with IK solutions that the gripper spans")
    plan = choose_plan(plans, list(failed_xy))
    uid = _aimed_at(cell, plan)
    target = cell.placed[uid].obj.name if uid is not None else ""
    errors = _pose_errors(cell, plan, uid)  # against the pose the plan was made for, before anything moves

    log = motion.ContactLog(allowed={uid} if uid is not None else set())
    cell.command_gripper(plan.opening)
    motion.move_joints(cell, plan.q_pre, log, "approach")
    recorder.side(cell, "pre-grasp")
    if log.collided():
        _retreat(cell)
        return row(False, "collision", log.describe(cell))
    if not motion.move_linear(cell, plan.T_world_tcp, log, "descend"):
        _retreat(cell)
        return row(False, "unreachable", "IK lost the straight descent")
    recorder.side(cell, "grasp")
    if log.collided():
        detail = log.describe(cell)
        _retreat(cell)
        return row(False, "collision", detail)
    motion.close_gripper(cell, log)
    log.carried = uid
    lifted = motion.move_linear(cell, plan.T_lift, log, "lift")
    motion.move_joints(cell, HOME_Q, log, "carry")
    cell.settle(0.3)
    recorder.side(cell, "handover")
    held = uid is not None and lifted and _held(cell, uid)
    detail = log.describe(cell)
    if held:
        cell.remove_object(uid)  # handed over
    motion.open_gripper(cell, cell.gripper.stroke, motion.ContactLog(), duration_s=0.2)
    _drop_lost(cell)
    if detail:
        return row(False, "collision", detail)
    if held:
        return row(True, "")
    pos_err, yaw_err = errors
    if uid is None or pos_err > 1000 * POSE_TOLERANCE_M or yaw_err > YAW_TOLERANCE_DEG:  # NaN compares False
        return row(False, "pose error", "aimed at no object" if uid is None else
                   f"grasp centre off by {pos_err:.1f} mm, yaw by {yaw_err:.1f} deg")
    return row(False, "slipped", "not between the fingers at the handover")


# --------------------------------------------------------------------------------------------------
# Protocols


@dataclass(frozen=True)
class Plan:
    """Which objects each trial of a protocol uses (drawn once from the seed)."""

    single: list[tuple[str, int]]         # (object name, placement index)
    clutter: list[tuple[str, list[str]]]  # (group kind, object names)


def protocol_plan(objects: list[SimObject], seed: int, quick: bool, placements: int = 10,
                  groups=(("cylinder", 6), ("box", 6), ("mixed", 8))) -> Plan:
    """The trials of the protocol over the chosen objects (6 cylinders and 6 boxes, or fewer if missing)."""
    cylinders = [o.name for o in objects if o.kind == "cylinder"]
    boxes = [o.name for o in objects if o.kind == "box"]
    if quick:
        picked = (cylinders[:2] + boxes[:1]) if len(cylinders) >= 2 else (cylinders + boxes)[:3]
        single = [(n, 0) for n in picked]
        groups = (("mixed", 1),)
    else:
        names = cylinders[:6] + boxes[:6]
        per_object = int(np.ceil(12 * placements / max(1, len(names))))
        single = [(n, k) for n in names for k in range(per_object)]
    pools = {"cylinder": cylinders[:6], "box": boxes[:6], "mixed": cylinders[:6] + boxes[:6]}
    rng = np.random.default_rng([seed, 99])
    clutter = []
    for kind, count in groups:
        pool = pools[kind] or pools["mixed"]
        for _ in range(count):
            n = int(rng.integers(3, 6)) if not quick else 3
            clutter.append((kind, [str(x) for x in rng.choice(pool, size=n, replace=len(pool) < n)]))
    return Plan(single, clutter)


def single_seed(seed: int, name: str, placement: int) -> list[int]:
    """The generator seed of a single-object trial: the run's seed, the object (by name), the placement."""
    return [seed, zlib.crc32(name.encode()), placement]


def clutter_seed(seed: int, group: int) -> list[int]:
    """The generator seed of clutter group ``group`` of the run seeded ``seed``."""
    return [seed, 1, group]


def check_layout(cell: Cell, objects: list[SimObject], trial_seed: list[int], clutter: bool,
                 scenery: Scenery | None = None) -> None:
    """Draw a trial's scene from a fresh generator of its seed, as the trial will (UserError when no layout
    fits): ``grasp eval`` checks every pending trial so before running any, and writes nothing when one fails.

    The trial then draws its scene again rather than reusing this one: each check resets the pybullet world
    (:meth:`grasp.cell.Cell.reset`), so a checked scene lasts only until the next check; reuse would mean one
    live world per pending trial (140 in the full protocol) and the generator's state after the draw carried
    into the trial. The twice-drawn scenes are paid once: other settings skip the check
    (:func:`grasp.evaluate.laid_out`)."""
    populate(cell, objects, np.random.default_rng(trial_seed), clutter, scenery)


def run_single(cell: Cell, obj: SimObject, trial_seed: list[int], perception, depth_noise: str,
               recorder: Recorder, index: int = 0, scenery: Scenery | None = None) -> list[Attempt]:
    """Single-object trial: ``obj`` at a random reachable place drawn from ``trial_seed`` alone, one attempt.

    (The evaluation seeds a trial by (seed, object, placement), so the quick subset repeats full-run trials.)
    """
    rng = np.random.default_rng(trial_seed)
    populate(cell, [obj], rng, clutter=False, scenery=scenery)
    return [attempt_pick(cell, perception, depth_noise, rng, recorder, "single", index, obj.kind, 0)]


def run_clutter(cell: Cell, objects: list[SimObject], index: int, kind: str, perception, depth_noise: str,
                seed: int, recorder: Recorder, scenery: Scenery | None = None) -> list[Attempt]:
    """Clutter group ``index``: pick in closed loop until the table is clear or ``n + 2`` attempts."""
    rng = np.random.default_rng(clutter_seed(seed, index))
    populate(cell, objects, rng, clutter=True, scenery=scenery)
    attempts = []
    while cell.placed and len(attempts) < len(objects) + 2:
        a = attempt_pick(cell, perception, depth_noise, rng, recorder, "clutter", index, kind, len(attempts),
                         failed_spots(attempts))
        attempts.append(a)
        if a.reason == "not detected":
            break
    return attempts


def group_succeeded(attempts: list[Attempt], n_objects: int) -> bool:
    """Every object delivered, with no failed attempt."""
    return len(attempts) == n_objects and all(a.success for a in attempts)
