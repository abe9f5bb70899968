"""The handover loop (``grasp eval --protocol feed``): a person puts objects down while the robot works.

An episode starts with an empty table (its scenery and distractors) and ``n`` objects that appear one
at a time at random moments (``ARRIVAL_S`` apart, in simulated time), each where a person would put it:
somewhere free in the work area, neither under the robot's hand nor on its way back to the handover pose
(where the person stands, and sees the arm coming), dropped from 1-3 cm with a
random yaw -- whatever the robot is doing then (:meth:`grasp.cell.Cell.at`); with no such place free, the
person waits (``WAIT_S``) and tries again. One of them is slid
instead: pushed across the table toward the work area's centre at 0.6-0.9 m/s, from 4-9 cm out, along a
free path, so that friction stops it about where a placed object would have stood.

The robot watches the live stream: frames at ``WATCH_HZ``, each detected (or labelled, for the oracle) and
fed to the online tracker of :mod:`detector.tracking`, whose 10-frame median is the paper's median. A
track is *at rest* when its window holds 10 detections with no restart and its centre stayed within
``REST_PX`` of their median; only objects at rest are grasped, so the slid one is followed while it
moves and taken once it stops. The robot carries each to the handover pose (its home posture, where the
person takes it) and looks again; with nothing at rest it keeps watching. As in dense clutter, the planner
takes a face away from where a grasp failed before first (:func:`grasp.trials.failed_spots`).

A look that moves nothing -- no depth on any face at rest (a glossy lid, a face lying flat on the table),
or no reachable grasp on any -- is not an attempt. The robot watches afresh (a new window of 10 frames)
and looks again; a face seen in ``MAX_LOOKS`` such looks is given up: it is no longer offered for a
grasp, and its miss is one row of the look's failure class (*pose error* or *unreachable*, "in 3
looks"). A face that moves (bumped by the arm) is a new face. Once every object has appeared and the
stream shows nothing at rest, the robot makes a still look as in clutter, in which a face found only
under the detector's thresholds is a guess it may grasp (a box the colour of the table); an episode ends
when that look moves nothing, when the table is clear, after ``n + 4`` attempts that moved the arm, or at
``MAX_EPISODE_S``.

Measured: the share of the objects that appeared which were delivered.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from detector.tracking import WINDOW, Tracker
from grasp.cell import HOME_Q, OBJECT_FRICTION, TABLE_FRICTION, Cell, SimObject
from grasp.clutter import footprint, yawed
from grasp.motion import tcp_path
from grasp.perception import Seen, capture_stream
from grasp.scenery import Scenery
from grasp.camera import CellLighting
from grasp.trials import (Attempt, Look, Recorder, attempt_pick, failed_spots, glossy, in_place, moved,
                          place_distractors, rest_poses, tipping_angle_deg)
from synthgen.geometry import convex_overlap, ellipse_to_polygon, rbox_iou, segment_distances

EPISODES = 4
OBJECTS_PER_EPISODE = 10
ARRIVAL_S = (2.0, 9.0)     # simulated seconds between two objects put down
WATCH_HZ = 10.0            # frames a second while watching
# A track at rest moved less than REST_PX over its window. Where 2 px stands (`python -m bench feed`): 1 px is
# 1.6 mm on the table at the work area's centre (fx 350 px, 0.548 m away), so 2 px is 3 mm; with the oracle a
# still object's centre strays 0.00 px, a can landing from 5 cm 1.4 px and a box slid at 0.8 m/s 7 px, for a
# few frames each (friction stops any slide within them). So in this cell the value only bounds how far a
# detector's boxes of a still object may jitter; that jitter is not yet measured.
REST_PX = 2.0
MAX_EPISODE_S = 400.0
HAND_CLEARANCE = 0.15      # m: nobody puts an object's outline this close to the hand's way to the handover pose
WAIT_S, MAX_WAITS = 2.0, 15  # with no free place, the person tries again this much later, up to this many times
SLIDE_SPEED = (0.6, 0.9)   # m/s
DROP_HEIGHT = (0.01, 0.03)  # m. Not up to 5 cm: the energy drink (5.4 cm wide, 13.6 tall) fell over in every drop
#                             from 5 cm onto the bare table, in none from 3 cm (`python -m bench feed`)
# Only objects this steady are slid. The friction angle is 26 deg (atan 0.8 x 0.6), but the push tips cans well
# above it: on the bare table the soup can (33.6 deg) tipped over in 5 of 9 slides at 0.6-0.9 m/s, the coffee cup
# (36.1 deg) in 1 of 9 (`python -m bench feed`).
MIN_SLIDE_TIPPING_DEG = 40.0
PUSH_AFTER_S = 0.3         # the slid object is pushed this long after it is set down
MAX_LOOKS = 3              # looks that move nothing, seeing a face at rest, before that face is given up


def feed_seed(seed: int, episode: int) -> list[int]:
    """The generator seed of feed episode ``episode`` of the run seeded ``seed``."""
    return [seed, 2, episode]


def feed_plan(objects: list[SimObject], seed: int, quick: bool) -> list[list[str]]:
    """The objects of each episode, in the order they appear (drawn from the protocol's objects)."""
    rng = np.random.default_rng([seed, 98])
    names = [o.name for o in objects]
    n_episodes, n_objects = (1, 2) if quick else (EPISODES, OBJECTS_PER_EPISODE)
    return [[str(x) for x in rng.choice(names, size=n_objects, replace=n_objects > len(names))]
            for _ in range(n_episodes)]


@dataclass
class Person:
    """Who puts the objects down: the schedule of one episode, and what appeared where."""

    objects: list[SimObject]
    rng: np.random.Generator
    slid: int                      # index of the object that is slid rather than put down
    appeared: list[int] = field(default_factory=list)   # body ids, in order
    slid_put_down: bool = False    # whether the slid object found a place
    failed: int = 0                # objects for which no free place was found, however long the person waited
    waits: dict[int, int] = field(default_factory=dict)  # how often each object's person waited for a place

    def put_down(self, cell: Cell, k: int) -> None:
        obj = self.objects[k]
        way = way_to_handover(cell)
        taken = [footprint(p.obj.primitive, cell.object_pose(u)) for u, p in cell.placed.items()]
        taken += [ellipse_to_polygon([*cell.client.getBasePositionAndOrientation(d)[0][:2], 2 * r, 2 * r, 0.0], n=16)
                  for d, r in ((d, cell.distractors[d].radius) for d in cell.distractors)]
        options = rest_poses(obj.primitive, cell.gripper.stroke)
        weights = np.array([w for _, w in options])
        for _ in range(200):
            T_rest = options[self.rng.choice(len(options), p=weights / weights.sum())][0]
            yaw = self.rng.uniform(-np.pi, np.pi)
            xy = np.array([0.5, 0.0]) + self.rng.uniform([-0.13, -0.22], [0.13, 0.22])
            T = yawed(T_rest, yaw, xy)
            if k == self.slid:  # pushed toward the centre from where friction stops it at xy
                speed = self.rng.uniform(*SLIDE_SPEED)
                direction = np.array([0.5, 0.0]) - xy
                direction /= max(np.linalg.norm(direction), 1e-9)
                stop = speed**2 / (2 * OBJECT_FRICTION * TABLE_FRICTION * 9.81)  # Bullet multiplies frictions
                T = yawed(T_rest, yaw, xy - stop * direction)
            path = [T] if k != self.slid else [yawed(T_rest, yaw, xy - f * stop * direction)
                                                 for f in np.linspace(0.0, 1.0, 8)]  # the slide's way, clear too
            outlines = [footprint(obj.primitive, P) for P in path]
            if min(_distance_to_path(o, way) for o in outlines) < HAND_CLEARANCE or any(
                    convex_overlap(_grown(o, 0.03), t) for o in outlines for t in taken):
                continue
            if not in_place(cell, obj, yawed(T_rest, yaw, xy)):
                continue
            T[2, 3] += 0.002 if k == self.slid else self.rng.uniform(*DROP_HEIGHT)
            uid = cell.add_object(obj, T, glossy=glossy(obj, self.rng))
            if k == self.slid:  # set down first: pushed in mid-drop, the landing's friction would tip it
                push = [*(speed * direction), 0.0]
                cell.at(cell.sim_time + PUSH_AFTER_S,
                        lambda c: c.client.resetBaseVelocity(uid, push, [0.0, 0.0, 0.0]) if uid in c.placed else None)
            self.appeared.append(uid)
            self.slid_put_down |= k == self.slid
            return
        self.waits[k] = self.waits.get(k, 0) + 1  # no free place now: wait for the arm to move away, or a grasp
        if self.waits[k] <= MAX_WAITS:
            cell.at(cell.sim_time + WAIT_S, lambda c: self.put_down(c, k))
        else:
            self.failed += 1


def way_to_handover(cell: Cell) -> np.ndarray:
    """The hand's xy (n, 2) along its move from where it is to the handover pose (:func:`grasp.motion.tcp_path`)."""
    return tcp_path(cell, cell.arm_q(), HOME_Q)[:, :2]


def _distance_to_path(outline: np.ndarray, path: np.ndarray) -> float:
    """The smallest distance (m) from a convex outline (M, 2) to a path (n, 2), from five points on each of the
    outline's edges (a path across the outline is not looked for: the clearance is larger than an object)."""
    ends = np.roll(outline, -1, axis=0)
    edges = (outline[:, None] + np.linspace(0.0, 1.0, 5, endpoint=False)[None, :, None] * (ends - outline)[:, None])
    edges = edges.reshape(-1, 2)
    return min(float(segment_distances(edges, a, b).min()) for a, b in zip(path[:-1], path[1:]))


def _grown(convex: np.ndarray, margin: float) -> np.ndarray:
    """A convex outline moved ``margin`` out from its centre at every vertex."""
    out = convex - convex.mean(axis=0)
    return convex + margin * out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)


class Watcher:
    """The live stream and its tracker: frames at ``WATCH_HZ`` while the world goes on."""

    def __init__(self, perception, depth_noise: str, rng: np.random.Generator):
        self.perception, self.depth_noise, self.rng = perception, depth_noise, rng
        self.tracker = Tracker()
        self.depths: deque = deque(maxlen=WINDOW)
        self.last_colour = None
        self.fruitless: list[tuple[Seen, int]] = []  # faces seen in looks that moved nothing, and in how many

    def frame(self, cell: Cell) -> None:
        """One frame: simulate to its time, capture it through the sensor, detect, track."""
        cell.settle(1.0 / WATCH_HZ)
        stream = capture_stream(cell, self.depth_noise, self.rng, n_frames=1, colour_frames=1)
        labels = self.perception.detect_stream(cell, stream)[0]
        self.tracked = self.tracker.update(labels)
        self.depths.append(stream.depth_m[0])
        self.last_colour = stream.colour_bgr[0]

    def at_rest(self) -> list[Seen]:
        """The faces of the tracks seen in the last frame that are at rest (see the module docstring), less
        those given up (:meth:`fruitless_look`)."""
        by_id = {t.track_id: t for t in self.tracker.tracks}
        out = []
        for d in self.tracked:
            track = by_id.get(d.track_id)
            if track is None or len(track.boxes) < WINDOW:
                continue
            centres = np.array(track.boxes)[:, :2]
            seen = Seen(d.shape, d.rbox, d.score, len(track.boxes))
            if np.max(np.linalg.norm(centres - d.rbox[:2], axis=1)) <= REST_PX and self.looks_at(seen) < MAX_LOOKS:
                out.append(seen)
        return out

    def looks_at(self, seen: Seen) -> int:
        """In how many looks that moved nothing this face was seen (the same shape, rbox IoU above 0.5)."""
        return next((n for s, n in self.fruitless if _same_face(s, seen)), 0)

    def fruitless_look(self, look: Look) -> list[Seen]:
        """Count ``look``, which moved nothing, against every face it saw; the faces given up with it (seen in
        ``MAX_LOOKS`` such looks: :meth:`at_rest` no longer offers them)."""
        given_up = []
        for seen in look.seen:
            n = self.looks_at(seen) + 1
            self.fruitless = [(s, k) for s, k in self.fruitless if not _same_face(s, seen)] + [(seen, n)]
            if n == MAX_LOOKS:
                given_up.append(seen)
        return given_up

    def look(self, cell: Cell, max_s: float) -> Look | None:
        """Watch until something is at rest (then its look) or ``max_s`` pass (None)."""
        start = cell.sim_time
        while cell.sim_time - start < max_s:
            self.frame(cell)
            seen = self.at_rest()
            if seen and len(self.depths) == WINDOW:
                return Look(self.last_colour, sorted(seen, key=lambda s: -s.score), tuple(self.depths))
        return None


def _same_face(a: Seen, b: Seen) -> bool:
    return a.shape == b.shape and rbox_iou(a.rbox, b.rbox) > 0.5


def run_feed(cell: Cell, objects: list[SimObject], episode: int, perception, depth_noise: str, seed: int,
             recorder: Recorder, scenery: Scenery | None = None) -> tuple[list[Attempt], dict]:
    """Feed episode ``episode``: (attempts, {"appeared", "delivered", "not_placed"} counts)."""
    rng = np.random.default_rng(feed_seed(seed, episode))
    cell.table_texture_bgr = scenery.table_texture(rng) if scenery is not None else None
    cell.reset()
    cell.lighting = CellLighting.sample(rng)
    if scenery is not None and scenery.distractors:
        place_distractors(cell, scenery, rng)
    steady = [k for k, o in enumerate(objects) if min(
        tipping_angle_deg(o.primitive, T) for T, _ in rest_poses(o.primitive, cell.gripper.stroke))
        >= MIN_SLIDE_TIPPING_DEG]
    person = Person(objects, rng, int(rng.choice(steady)) if steady else -1)
    t = cell.sim_time
    for k in range(len(objects)):
        cell.at(t, lambda c, k=k: person.put_down(c, k))
        t += rng.uniform(*ARRIVAL_S)
    last_arrival = t
    watcher = Watcher(perception, depth_noise, rng)
    attempts: list[Attempt] = []
    start = cell.sim_time
    while sum(map(moved, attempts)) < len(objects) + 4 and cell.sim_time - start < MAX_EPISODE_S:
        if not cell.placed and not cell.events:
            break  # all appeared and all taken
        look = watcher.look(cell, max_s=max(2.0, last_arrival - cell.sim_time + 2.0))
        if look is None:
            if cell.events:
                continue
            # Everything has appeared and the stream sees nothing at rest: a still look, whose faces found only
            # under the thresholds may be grasped (as in clutter), before what is left is left.
            a = attempt_pick(cell, perception, depth_noise, rng, recorder, "feed", episode, "feed", len(attempts),
                             failed_spots(attempts))
            if not moved(a):
                break
            attempts.append(a)
            watcher.depths.clear()
            continue
        a = attempt_pick(cell, perception, depth_noise, rng, recorder, "feed", episode, "feed", len(attempts),
                         failed_spots(attempts), look)
        watcher.depths.clear()  # the arm moved through the view, or the look gave nothing to grasp: watch afresh
        if moved(a):
            attempts.append(a)
        else:  # a look, not an attempt; a face given up after MAX_LOOKS of them is one row of the look's class
            attempts += [replace(a, attempt=len(attempts) + i, detail=f"{a.detail} in {MAX_LOOKS} looks")
                         for i, _ in enumerate(watcher.fruitless_look(look))]
    slid = objects[person.slid].name if person.slid >= 0 else "-"
    # By name, not body id: pybullet gives a removed (delivered) body's id to the next one added; an episode's
    # objects are distinct when the protocol has as many as an episode puts down (feed_plan).
    return attempts, {"appeared": len(person.appeared), "delivered": sum(a.success for a in attempts),
                      "not_placed": person.failed, "left_on_table": len(cell.placed), "slid_object": slid,
                      "slid_delivered": person.slid_put_down and any(a.success and a.object == slid for a in attempts)}
