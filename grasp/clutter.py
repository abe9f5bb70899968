"""Dense clutter as the paper grasps it, "from a densely packed pile": objects that touch, boxes stacked
on boxes and boxes leaning on their neighbours, settled by pybullet.

A group is laid out from its generator alone:

1. each object gets a resting pose (:func:`grasp.trials.rest_poses`) and a yaw;
2. in a group with two boxes or more, with probability ``STACK_P`` a smaller box lies on a larger one
   (its centre within the lower top, a random yaw);
3. the others are packed on the table, largest first: each is pushed toward the pile's centre from the
   side (of 8 drawn) that keeps the pile most compact, until its footprint (the convex hull of the
   primitive seen from above) meets the others', then left touching (probability ``TOUCH_P``) or a gap
   of 5-15 mm away -- as tight as real footprints allow, not as circumscribed circles do;
4. with probability ``LEAN_P`` one box leans: it is laid with one end on the edge of the lowest object of
   the pile, tilted about its short axis until its other end meets the table (tilt ``<= MAX_LEAN_DEG``,
   else it lies beside the pile);
5. everything is dropped from 2 mm and simulated until it rests (``SETTLE_S``).

A layout is drawn again when something ends outside the camera's view or the arm's reach, falls over
(a cylinder on its side, a box on an edge: no top face within 25 degrees of up), or does not come to
rest -- and when the gripper could not take the pile apart even knowing it exactly: a two-finger
gripper needs room for its pads on both sides of what it takes, and two boxes pressed together along
their long sides, with a third at each end, leave none. A person stacking a pile for this robot would
not build that one; the trial records how many settled piles were drawn again for it. Seen from the camera, tall objects hide parts of their neighbours: the occlusion is the scene's own.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from grasp.cell import Cell, SimObject, top_face
from synthgen.errors import UserError
from synthgen.geometry import convex_overlap

STACK_P = 0.5
TOUCH_P = 0.6
LEAN_P = 0.35
MAX_LEAN_DEG = 22.0  # its top stays within the 25 degrees of a top face
GAP_M = (0.005, 0.015)
SETTLE_S = 1.5
REST_SPEED = 0.01  # m/s: slower than this, an object is at rest
CENTRE_XY = (0.50, 0.0)


def yawed(T_rest: np.ndarray, yaw: float, xy, z: float = 0.0) -> np.ndarray:
    """``T_world_obj`` of an object in resting pose ``T_rest`` turned by ``yaw`` about world +z, put at ``xy``
    with its mesh origin at height ``z``."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [xy[0], xy[1], z]
    return T @ T_rest


def primitive_points(primitive) -> np.ndarray:
    """Points on the primitive's outline (mesh frame): a box's corners, a cylinder's two rims."""
    sx, sy, sz = primitive.size_m
    if primitive.kind == "cylinder":
        a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        rim = np.stack([sx / 2 * np.cos(a), sy / 2 * np.sin(a)], 1)
        return np.vstack([np.column_stack([rim, np.zeros(24)]), np.column_stack([rim, np.full(24, sz)])])
    return np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2) for z in (0.0, sz)])


def footprint(primitive, T_world_obj: np.ndarray) -> np.ndarray:
    """The object's outline seen from above: the convex hull (M, 2) of its outline points in world xy."""
    pts = (T_world_obj[:3, :3] @ primitive_points(primitive).T).T[:, :2] + T_world_obj[:2, 3]
    return cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)


def _height(primitive, T: np.ndarray) -> float:
    """The top of the object posed by ``T`` (a rest pose, or a pose in the world)."""
    return float(np.max((T[:3, :3] @ primitive_points(primitive).T)[2] + T[2, 3]))


def _overlaps(poly: np.ndarray, others: list[np.ndarray]) -> bool:
    return any(convex_overlap(poly, q) for q in others)


def _push_against(primitive, T_rest, yaw, centre, placed: list[np.ndarray], rng, gap: float, directions: int = 8):
    """An object pushed in from outside toward the pile's ``centre`` until it meets the pile, then ``gap`` off:
    of ``directions`` random directions, the one that keeps the pile most compact (None if all fail)."""
    best, best_reach = None, np.inf
    for angle in rng.uniform(-np.pi, np.pi, directions):
        d = np.array([np.cos(angle), np.sin(angle)])
        for r in np.arange(0.0, 0.5, 0.002):  # from the centre outward: the first free place touches the pile
            T = yawed(T_rest, yaw, centre + r * d)
            poly = footprint(primitive, T)
            if not _overlaps(poly, placed):
                T = yawed(T_rest, yaw, centre + (r + gap) * d)
                reach = float(np.max(np.linalg.norm(poly - centre, axis=1)))
                if reach < best_reach:
                    best, best_reach = T, reach
                break
    return best


def _lean(primitive, T_rest, yaw, support_poly, support_height, rng):
    """A box pose with one end over ``support_poly`` at ``support_height``, the other end on the table."""
    extent = np.abs(T_rest[:3, :3]) @ primitive.size_m
    length = float(max(extent[0], extent[1]))
    overlap = rng.uniform(0.08, 0.15) * length  # one end on the support's edge
    run = length - overlap
    if support_height >= run * np.sin(np.radians(MAX_LEAN_DEG)):
        return None
    tilt = np.arcsin(support_height / run)
    centre = support_poly.mean(axis=0)
    long_axis_yaw = yaw + (0.0 if extent[0] >= extent[1] else np.pi / 2)
    d = np.array([np.cos(long_axis_yaw), np.sin(long_axis_yaw)])
    # the support's half-depth along d, then the box's centre run/2 - overlap/2 beyond the support's edge
    half_support = float(np.max((support_poly - centre) @ d))
    box_centre = centre + (half_support + length / 2 - overlap) * d
    T = yawed(T_rest, yaw, box_centre)
    axis = np.array([-d[1], d[0], 0.0])  # horizontal, across the long axis: the end toward the support rises
    R = Rotation.from_rotvec(axis * tilt).as_matrix()
    low_end = np.array([*(box_centre + length / 2 * d), 0.0])  # stays on the table: the far end's bottom edge
    T_tilt = np.eye(4)
    T_tilt[:3, :3] = R
    T_tilt[:3, 3] = low_end - R @ low_end
    T = T_tilt @ T
    T[2, 3] += 0.002
    return T


def dense_layout(cell: Cell, objects: list[SimObject], rng: np.random.Generator, in_place, glossy, clearable,
                 restarts: int = 30) -> tuple[list[int], int]:
    """Place and settle ``objects`` densely (see the module docstring): their body ids in ``objects``' order,
    and how many settled layouts were drawn again for ``clearable``.

    ``in_place(obj, T_world_obj) -> bool`` says whether an object's settled pose is in view and reach;
    ``glossy(obj, rng) -> bool`` draws whether its surface is glossy; ``clearable(uids) -> bool`` whether
    the gripper can take the settled pile apart at all (:func:`grasp.trials.clearable`).
    """
    from grasp.trials import rest_poses

    stroke = cell.gripper.stroke
    blocked = 0
    for _ in range(restarts):
        cell.clear_objects()
        poses = []
        for obj in objects:
            options = rest_poses(obj.primitive, stroke)
            p = np.array([w for _, w in options])
            poses.append((options[rng.choice(len(options), p=p / p.sum())][0], rng.uniform(-np.pi, np.pi)))
        boxes = [i for i, o in enumerate(objects) if o.kind == "box"]
        area = {i: float(np.prod(np.sort(np.abs(poses[i][0][:3, :3]) @ objects[i].primitive.size_m)[1:]))
                for i in range(len(objects))}
        stacked = None
        if len(boxes) >= 2 and rng.random() < STACK_P:
            lower = max(boxes, key=lambda i: area[i])
            smaller = [i for i in boxes if i != lower and area[i] < area[lower]]
            if smaller:
                stacked = (lower, int(rng.choice(smaller)))
        leaning = None
        free_boxes = [i for i in boxes if stacked is None or i not in stacked]
        if free_boxes and len(objects) >= 2 and rng.random() < LEAN_P:
            leaning = int(rng.choice(free_boxes))
        centre = np.array(CENTRE_XY) + rng.uniform(-0.04, 0.04, 2)
        T_of: dict[int, np.ndarray] = {}
        polys: list[np.ndarray] = []
        # largest footprints first, each pushed against the pile from the most compact side
        ground = sorted((i for i in range(len(objects)) if i != leaning and (stacked is None or i != stacked[1])),
                        key=lambda i: -area[i])
        ok = True
        for k, i in enumerate(ground):
            T_rest, yaw = poses[i]
            if k == 0:
                T = yawed(T_rest, yaw, centre)
            else:
                gap = 0.0 if rng.random() < TOUCH_P else rng.uniform(*GAP_M)
                T = _push_against(objects[i].primitive, T_rest, yaw, centre, polys, rng, gap)
                if T is None:
                    ok = False
                    break
            T_of[int(i)] = T
            polys.append(footprint(objects[i].primitive, T))
        if not ok:
            continue
        if stacked is not None:
            lower, upper = stacked
            T_low = T_of[lower]
            top = top_face(objects[lower].primitive, T_low)
            offset = rng.uniform(-0.01, 0.01, 2)
            T_rest, yaw = poses[upper]
            T_of[upper] = yawed(T_rest, yaw, T_low[:2, 3] + offset, _height(objects[lower].primitive, poses[lower][0]))
            if top is None:
                continue
        if leaning is not None:
            T_rest, yaw = poses[leaning]
            support = min(T_of, key=lambda j: _height(objects[j].primitive, T_of[j]))  # the lowest: the least tilt
            T = _lean(objects[leaning].primitive, T_rest, yaw, footprint(objects[support].primitive, T_of[support]),
                      _height(objects[support].primitive, T_of[support]), rng)
            others = [poly for g, poly in zip(ground, polys) if g != support]
            if T is None or _overlaps(footprint(objects[leaning].primitive, T), others):
                T = _push_against(objects[leaning].primitive, T_rest, yaw, centre, polys, rng, 0.0)  # lies beside
                if T is None:
                    continue
            T_of[leaning] = T
        uids = []
        for i, obj in enumerate(objects):
            T = T_of[i].copy()
            T[2, 3] += 0.002
            uids.append(cell.add_object(obj, T, glossy=glossy(obj, rng)))
        if settle_until_rest(cell, uids) and all(
                top_face(cell.placed[u].obj.primitive, cell.object_pose(u)) is not None
                and in_place(cell.placed[u].obj, cell.object_pose(u)) for u in uids):
            if clearable(uids):
                return uids, blocked
            blocked += 1
    if blocked == restarts:
        raise UserError(f"no settled pile of {', '.join(o.name for o in objects)} could be taken apart by the gripper "
                        f"({restarts} piles drawn); leave one of them out of the --library given to 'synthgen grasp eval'")
    largest = max(objects, key=lambda o: float(np.linalg.norm(o.primitive.size_m)))
    raise UserError(f"cannot place {', '.join(o.name for o in objects)} together in reach of the arm and in view of "
                    f"the camera ({restarts} piles drawn): the largest, {largest.name} "
                    f"({' x '.join(f'{v * 1000:.0f}' for v in largest.primitive.size_m)} mm), may be too large for the "
                    "cell's table; leave it out of the --library given to 'synthgen grasp eval'")


def settle_until_rest(cell: Cell, uids: list[int], seconds: float = SETTLE_S) -> bool:
    """Simulate ``seconds``, then up to as long again until every body in ``uids`` is at rest; whether it is."""
    cell.settle(seconds)
    for _ in range(int(seconds / 0.1)):
        if all(np.linalg.norm(cell.client.getBaseVelocity(u)[0]) < REST_SPEED for u in uids):
            return True
        cell.settle(0.1)
    return False
