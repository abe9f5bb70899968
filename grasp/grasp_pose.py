"""From a seen top face and registered depth to a top-down grasp: where, at which yaw, how deep, how wide.

1. Depth of the face: in each frame the median of the valid depth pixels near the face's centre pixel
   (inside the face), then the median over the frames that have one -- robust to holes and outliers.
   If no frame has depth near the centre, the valid pixels anywhere inside the face are used; for an
   ellipse whose centre no frame has depth for and which gives no height above the table that way (a
   glossy lid mirroring the light into the lens), the height comes from its can's wall (:func:`top_from_wall`).
2. The centre pixel and that depth give a point on the top face; its height fixes the top plane.
   Casting the face's outline (rbox corners, or the ellipse as a polygon) onto that plane gives the
   face in the world without perspective bias: its area centroid is the grasp centre (the ellipse
   centre is not the circle centre's image), its extents the object's width, and for a box the
   direction of its shorter side the closing direction of the fingers.
   For a rectangle the detector's outline is then replaced by the face refit from depth
   (:func:`refit_top_face`): a rotated box's rbox can be off by 15-20 degrees and clip part of a large
   face, while the registered depth shows the whole flat top. Both perception modes take this step.
3. What lies around the face comes from the depth itself (:class:`HeightMap`): every point the camera
   sees, less the face's own object. That covers neighbours that touch it, boxes it stands on, boxes
   leaning on it, distractors and anything the detector missed.
4. Yaw: boxes close across the shorter side (two wrist turns, or four for a square face), at the centre or
   off it along the long side (:func:`grasp_offsets`); cylinders try twelve yaws through the axis. For
   each, the fingertips go half the way down from the top to what lies under the finger pads
   (:func:`grasp_room`: the table, or the lower box of a stack), or only ``SHALLOW_GRIP`` down, and the
   candidate is scored by the free space around its pads, palm and wrist (clear or not), then by nearness to
   the centre, then by the free space, the usual grip first, then by how far the arm has to turn from its
   rest posture; candidates without IK solutions for pre-grasp, grasp and lift are dropped, and so are those
   whose wrist links would hit something at the grasp (:func:`arm_clearance`). The pre-grasp and the lift
   are raised until the arcs to and from the home posture pass over what the depth shows (:func:`clear_way`),
   and the lift clears the tallest neighbour (:func:`tallest_neighbour`). A face with no candidate left is
   not grasped at all.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from grasp import ur5
from grasp.cell import HOME_Q, Cell, top_down_tcp
from grasp.motion import tcp_path
from grasp.perception import Seen, face_polygon_px, polygon_mask
from synthgen.geometry import (deproject_points, polygon_area, polygon_iou, polygon_to_rbox, ray_plane_points,
                               rbox_to_polygon, segment_distances)
from synthgen.scene import Camera

CENTRE_WINDOW = 0.3       # depth window radius, as a fraction of the face's smaller half-size (px)
DEPTH_FRACTION = 0.5      # fingertips go this fraction of the object height below the top
MIN_TIP_HEIGHT = 0.010    # m above the table
OPENING_MARGIN = 0.020    # m of free travel per finger beyond the object's width
PRE_GRASP_HEIGHT = 0.08   # m above the tallest nearby top
LIFT_HEIGHT = 0.15        # m
CARRY_MARGIN = 0.02       # m: on its way home the carried object passes this far above what the depth shows
GRIPPER_REACH = 0.095     # m: the gripper's footprint about the TCP (the palm's half-diagonal), on the approach
ENOUGH_CLEARANCE = 0.02   # m: beyond this, more free space around the fingers does not make a grasp better
MIN_CLEARANCE = 0.005     # m: less, and a finger may graze what the camera sees only from one side
MIN_GRIP = 0.015          # m of the object's height the pads must hold
SHALLOW_GRIP = 0.025      # m: the shallower grip tried beside the usual one, where that one has little room
OWN_MARGIN = 0.006        # m: depth points this close outside a face's outline are its own object's walls ...
OWN_RISE = 0.010          # ... or rim, when no more than this above its top
RIM_MARGIN = 0.020        # m: to the lift, points this close outside a face and no higher are its own rim
CYLINDER_YAWS = 12
WRIST_HALF_SIZE = 0.05    # m: half the footprint of the wrist housings above the palm
ARM_LINKS = (3, 4, 5)     # the wrist links (link4-link6, 0-based) checked against what the depth shows
MAX_OFFSET_SHARE = 0.4    # a box may be grasped off-centre by up to this share of its half-length ...
OFFSET_STEPS = 2          # ... tried in this many steps to each side
PLANE_TOLERANCE = 0.006   # m: a pixel is on the top plane when its deprojected height is this close to it
MIN_PLANE_PIXELS = 40     # fewer top-plane pixels than this: keep the detector's outline
WALL_BAND_PX = 7          # on-plane strips thinner than this are a taller neighbour's wall crossing the plane
MAX_REFIT_GROWTH = 4.0    # a refit face larger than this times the detected one leaked: keep the detection
MIN_REFIT_SHARE = 0.5     # ... one smaller than this share of it is a fragment between holes (a glossy top),
MIN_SPILL_SHARE = 0.5     # unless this share of the rest of the detected face is other surfaces (it spilled over)
MIN_TOP_HEIGHT = 0.01     # m: a "face" this close to the table is the table, not an object
WALL_RING = 0.3           # a lid with no depth: its can's wall is sought this share of the ellipse beyond it
WALL_TOLERANCE = 0.004    # m: a wall point lies this close to the cylinder its lid's height makes ...
MIN_WALL_PIXELS = 30      # ... and at least this many must, or the height stays unknown
MAX_TOP_HEIGHT = 0.45     # m: the tallest top a wall is fitted up to
MIN_TOP_TILT_DEG = 4.0    # a fitted top plane tilted less is level, up to depth noise
MAX_TOP_TILT_DEG = 30.0   # ... and one tilted further is not one plane: keep the level one


@dataclass(frozen=True)
class Face3D:
    """A seen top face located in the world."""

    seen: Seen
    centre_world: np.ndarray      # (3,) centre of the top face
    polygon_xy: np.ndarray        # (N, 2) its outline on the top plane, world xy
    width: float                  # shorter extent (m); the diameter for a circle
    length: float                 # longer extent (m)
    short_axis_yaw: float         # rad, world direction of the shorter extent (rectangles)

    @property
    def top_z(self) -> float:
        return float(self.centre_world[2])


@dataclass(frozen=True)
class GraspPlan:
    """A top-down grasp of one face, with the joint solutions that make it reachable."""

    face: Face3D
    closing_yaw: float
    opening: float
    T_world_tcp: np.ndarray       # at the grasp
    pre_height: float             # TCP z at the pre-grasp
    lift_height: float            # TCP z after the lift
    clearance: float              # m of free space around the pads, palm and wrist (>= 0: see plan_grasp)
    q_pre: np.ndarray
    q_grasp: np.ndarray
    q_lift: np.ndarray

    @property
    def T_pre(self) -> np.ndarray:
        return _at(self.T_world_tcp, self.pre_height)

    @property
    def T_lift(self) -> np.ndarray:
        return _at(self.T_world_tcp, self.lift_height)


def _disk_mask(shape, centre, radius) -> np.ndarray:
    H, W = shape
    v, u = np.ogrid[:H, :W]
    return (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius**2


def face_depth(seen: Seen, depths: tuple[np.ndarray, ...], whole_face: bool = True) -> float | None:
    """Median over the frames of the median valid depth near the face centre (m); where no frame has any
    there, the same over the whole face (unless ``whole_face`` is False); None when that has none either."""
    shape = depths[0].shape
    inside = polygon_mask(shape, face_polygon_px(seen))
    radius = max(2.0, CENTRE_WINDOW * seen.rbox[3] / 2)
    for region in [inside & _disk_mask(shape, seen.rbox[:2], radius)] + ([inside] if whole_face else []):
        per_frame = [float(np.median(d[region & (d > 0)])) for d in depths if np.any(region & (d > 0))]
        if per_frame:
            return float(np.median(per_frame))
    return None


def top_plane_normal(pts_world: np.ndarray, inside: np.ndarray, top_z: float) -> np.ndarray:
    """The unit normal (up) of the plane through the face: fitted to the points ``inside`` the seen face
    that lie near ``top_z``, refit on those within ``PLANE_TOLERANCE`` of the first fit. Straight up when
    too few points, when the fit tilts less than ``MIN_TOP_TILT_DEG`` (depth noise, not a tilt) or more
    than ``MAX_TOP_TILT_DEG`` (not one plane). A box leaning on a neighbour has a tilted top."""
    up = np.array([0.0, 0.0, 1.0])
    near = pts_world[inside & (np.abs(pts_world[:, 2] - top_z) < 3 * PLANE_TOLERANCE)]
    for _ in range(2):
        if len(near) < MIN_PLANE_PIXELS:
            return up
        centre = np.median(near, axis=0)
        _, _, vt = np.linalg.svd(near - centre, full_matrices=False)
        n = vt[2] if vt[2, 2] > 0 else -vt[2]
        near = near[np.abs((near - centre) @ n) < PLANE_TOLERANCE]
    tilt = np.degrees(np.arccos(min(1.0, n[2])))
    return n if MIN_TOP_TILT_DEG <= tilt <= MAX_TOP_TILT_DEG else up


def median_depth(depths: tuple[np.ndarray, ...]) -> np.ndarray:
    """Per pixel the median of the frames' valid depths (> 0), NaN where none has one: ``np.nanmedian`` over
    the frames, by one sort -- 2-4 times faster than its masked-array path (``python -m bench grasp``)."""
    stack = np.stack(depths).astype(np.float64)
    stack[stack <= 0] = np.nan
    ordered = np.sort(stack, axis=0)  # NaN last
    n = np.count_nonzero(stack == stack, axis=0)
    lower = np.take_along_axis(ordered, (np.maximum(n - 1, 0) // 2)[None], axis=0)[0]
    upper = np.take_along_axis(ordered, np.minimum(n // 2, len(stack) - 1)[None], axis=0)[0]
    return (lower + upper) / 2  # NaN where n = 0: both are NaN


def refit_top_face(camera: Camera, seen: Seen, median_m: np.ndarray, top_z: float,
                   detected_xy: np.ndarray) -> np.ndarray | None:
    """The top face's outline (4, 2) in world xy refit from depth, or None when depth cannot tell.

    What: the per-pixel median depth of the frames (``median_m``, :func:`median_depth`) is deprojected; a plane
    is fitted to the points of the seen face (:func:`top_plane_normal`: level for a box on the table, tilted for
    one leaning on a neighbour); the pixels within ``PLANE_TOLERANCE`` of it and connected to the centre pixel
    are the top face, once strips thinner than ``WALL_BAND_PX`` are opened away (where a taller neighbour's
    wall crosses the plane's height, that band would join the neighbour's footprint to the face); their rays
    cut that plane, and the minimum-area rectangle of those points seen from above (grown by one pixel's
    footprint, as pixel centres stop half a pixel short of each edge) is the face.
    Why: the detector's rectangle angle is off by 13-21 degrees on average and its box may cover only
    part of a large face; a wrong yaw or size makes the fingers close on a corner or miss. The depth
    shows the flat top whole, as a real pipeline would segment it. ``None`` (keep the detection)
    when fewer than ``MIN_PLANE_PIXELS`` are found, when the segment is ``MAX_REFIT_GROWTH`` times the
    detected face (it leaked into something of the same height), or less than ``MIN_REFIT_SHARE`` of it
    while the rest of the detected face is mostly holes or more of the plane (a fragment between the holes
    of a glossy top). A small segment is kept when the rest is mostly other surfaces: the detection spilled
    over a side face or a neighbour (a box standing on edge, its narrow top boxed together with its side).
    """
    H, W = median_m.shape
    v, u = np.nonzero(np.isfinite(median_m))
    uv = np.stack([u, v], axis=1).astype(np.float64)
    pts = deproject_points(camera.K, camera.T_world_cam, uv, median_m[v, u])
    # the seen face shrunk to 70 % about its centre: its own pixels
    core = polygon_mask((H, W), seen.rbox[:2] + 0.7 * (face_polygon_px(seen) - seen.rbox[:2]))
    normal = top_plane_normal(pts, core[v, u], top_z)
    centre_world = ray_plane_points(camera.K, camera.T_world_cam, seen.rbox[None, :2], top_z)[0]
    plane_z = float(centre_world @ normal / normal[2])  # the plane through the centre, at x = y = 0
    on_plane = np.zeros((H, W), np.uint8)
    keep = np.abs((pts - centre_world) @ normal) < PLANE_TOLERANCE
    on_plane[v[keep], u[keep]] = 1
    other_surface = np.isfinite(median_m)
    other_surface[v[keep], u[keep]] = False
    on_plane = cv2.morphologyEx(on_plane, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))  # bridge noise pinholes
    on_plane = cv2.morphologyEx(on_plane, cv2.MORPH_OPEN, np.ones((WALL_BAND_PX, WALL_BAND_PX), np.uint8))
    _, labels = cv2.connectedComponents(on_plane, connectivity=8)
    near = labels[_disk_mask((H, W), seen.rbox[:2], max(2.0, CENTRE_WINDOW * seen.rbox[3] / 2))]
    near = near[near > 0]
    if near.size == 0:
        return None
    segment = labels == np.bincount(near).argmax()
    vs, us = np.nonzero(segment)
    if len(us) < MIN_PLANE_PIXELS:
        return None
    pts_xy = ray_plane_points(camera.K, camera.T_world_cam, np.stack([us, vs], 1).astype(np.float64), plane_z,
                              normal)[:, :2]
    (cx, cy), (w, h), angle = cv2.minAreaRect(pts_xy.astype(np.float32))
    pixel_m = np.sqrt(polygon_area(detected_xy) / max(1.0, polygon_area(face_polygon_px(seen))))
    rbox = np.array([cx, cy, w + pixel_m, h + pixel_m, angle], float)
    detected_area = polygon_area(detected_xy)
    if rbox[2] * rbox[3] > MAX_REFIT_GROWTH * detected_area:
        return None
    if rbox[2] * rbox[3] < MIN_REFIT_SHARE * detected_area:
        rest = polygon_mask((H, W), face_polygon_px(seen)) & ~segment
        if np.count_nonzero(rest & other_surface) < MIN_SPILL_SHARE * np.count_nonzero(rest):
            return None
    return rbox_to_polygon(rbox)


def locate_face(camera: Camera, seen: Seen, depths: tuple[np.ndarray, ...], median_m: np.ndarray,
                refit: bool = True) -> Face3D | None:
    """The face in the world from its centre pixel and depth (see the module docstring), or None.

    ``median_m`` is ``median_depth(depths)``, computed once per look for all its faces and its height map.

    None too when the "face" lies on the table (below ``MIN_TOP_HEIGHT``): a false detection, such as the hole
    of a roll of tape -- unless it is an ellipse with no depth near its centre in any frame, whose can's wall
    gives it a height (:func:`top_from_wall`): a glossy lid has no depth of its own, and what little its outline
    holds may be the table seen past its rim.
    ``refit=False`` keeps a rectangle's detected outline (to show what the detector alone contributes).
    """
    z_cam = face_depth(seen, depths)
    top_z = None if z_cam is None else float(deproject_points(camera.K, camera.T_world_cam, seen.rbox[:2], [z_cam])[0, 2])
    if (seen.shape == "ellipse" and (top_z is None or top_z < MIN_TOP_HEIGHT)
            and face_depth(seen, depths, whole_face=False) is None):  # a glossy lid: its centre blind in every
        top_z = top_from_wall(camera, seen, median_m)                   # frame, the table seen past its rim
    if top_z is None or top_z < MIN_TOP_HEIGHT:
        return None
    poly = ray_plane_points(camera.K, camera.T_world_cam, face_polygon_px(seen), top_z)[:, :2]
    if seen.shape == "rectangle" and refit:
        refitted = refit_top_face(camera, seen, median_m, top_z, poly)
        poly = poly if refitted is None else refitted
    fit = polygon_to_rbox(poly)  # world xy metres; centre = area centroid
    if seen.shape == "ellipse":
        width = length = 2.0 * float(np.sqrt(polygon_area(poly) / np.pi))
        short_yaw = 0.0
    else:
        length, width = float(fit[2]), float(fit[3])
        short_yaw = float(np.radians(fit[4]) + np.pi / 2)
    return Face3D(seen, np.array([fit[0], fit[1], top_z]), poly, width, length, short_yaw)


def top_from_wall(camera: Camera, seen: Seen, median_m: np.ndarray) -> float | None:
    """The height (m) of a can's lid that has no depth, from its wall, or None.

    Why: a glossy lid mirrors the light into the lens as one flat patch, so stereo finds no depth on any of it,
    while the curved wall below still has some. Cast onto the plane at height h, the ellipse is a circle
    (centre c, radius r). The wall is the largest set of valid depth points just outside the ellipse that lie on
    one such vertical cylinder below its h; the height is then where those points' mean distance from the
    circle is zero -- at the wrong h the circle slides along the camera's rays and grows or shrinks, off the wall.
    """
    grown = np.array(seen.rbox, dtype=np.float64)
    grown[2:4] *= 1.0 + 2.0 * WALL_RING
    outline = face_polygon_px(seen)
    ring = polygon_mask(median_m.shape, face_polygon_px(replace(seen, rbox=grown)))
    ring &= ~polygon_mask(median_m.shape, outline) & (median_m > 0)
    v, u = np.nonzero(ring)
    if len(u) < MIN_WALL_PIXELS:
        return None
    pts = deproject_points(camera.K, camera.T_world_cam, np.stack([u, v], axis=1).astype(np.float64), median_m[v, u])
    heights = np.arange(MIN_TOP_HEIGHT, MAX_TOP_HEIGHT, WALL_TOLERANCE / 4)
    off_wall = np.empty((len(heights), len(pts)))  # signed distance of each point from each height's cylinder
    for i, h in enumerate(heights):
        circle = ray_plane_points(camera.K, camera.T_world_cam, outline, h)[:, :2]
        centre, radius = circle.mean(axis=0), np.sqrt(polygon_area(circle) / np.pi)
        off_wall[i] = np.hypot(*(pts[:, :2] - centre).T) - radius
    below = (pts[None, :, 2] < heights[:, None] + WALL_TOLERANCE) & (pts[None, :, 2] > MIN_TOP_HEIGHT)
    on_wall = (np.abs(off_wall) < WALL_TOLERANCE) & below
    best = int(np.argmax(on_wall.sum(axis=1)))
    if on_wall[best].sum() < MIN_WALL_PIXELS:
        return None
    mean_off = off_wall[:, on_wall[best]].mean(axis=1)
    crossings = np.nonzero(np.sign(mean_off[:-1]) != np.sign(mean_off[1:]))[0]
    if not len(crossings):
        return float(heights[best])
    i = int(crossings[np.argmin(np.abs(crossings - best))])
    return float(heights[i] + (heights[i + 1] - heights[i]) * mean_off[i] / (mean_off[i] - mean_off[i + 1]))


def distinct_faces(faces: list[Face3D], max_iou: float = 0.5) -> list[Face3D]:
    """The faces, best score first, without those that overlap a better one by more than ``max_iou``.

    Why: at the grasp's low detection threshold one face can be detected twice (two rboxes, or an
    ellipse and a rectangle); refit from depth they are the same face, and a twin would count as a
    neighbour in the way of the fingers.
    """
    kept: list[Face3D] = []
    for f in sorted(faces, key=lambda f: -f.seen.score):
        if all(polygon_iou(f.polygon_xy, k.polygon_xy) <= max_iou for k in kept):
            kept.append(f)
    return kept


@dataclass(frozen=True)
class HeightMap:
    """What the camera sees of the table and everything on it: the world points (N, 3) of the frames'
    per-pixel median depth. The planner keeps the fingers, palm and wrist clear of them -- neighbours,
    distractors, anything undetected -- and finds what the finger tips would land on."""

    points: np.ndarray

    @classmethod
    def from_depth(cls, camera: Camera, median_m: np.ndarray, step: int = 2) -> "HeightMap":
        """From the frames' per-pixel median depth (:func:`median_depth`), every ``step``-th pixel in each
        direction (the fingers are wider than 2 pixels' footprint)."""
        depth = median_m[::step, ::step]
        v, u = np.nonzero(np.isfinite(depth))
        uv = np.stack([u, v], axis=1).astype(np.float64) * step
        return cls(deproject_points(camera.K, camera.T_world_cam, uv, depth[v, u]))

    def around(self, face: Face3D, radius: float = 0.25) -> np.ndarray:
        """Points within ``radius`` (xy) of the face that are not the face's own object: neither on or under
        its top (within ``OWN_MARGIN`` of its outline, up to ``OWN_RISE`` above it) -- its walls seen obliquely."""
        p = self.points
        near = p[np.hypot(p[:, 0] - face.centre_world[0], p[:, 1] - face.centre_world[1]) < radius]
        return near[~_own(face, near, OWN_MARGIN)]


def _own(face: Face3D, pts: np.ndarray, margin: float) -> np.ndarray:
    """Which points lie within ``margin`` outside the face's outline and no more than ``OWN_RISE`` above it."""
    return (outside_distance(face.polygon_xy, pts[:, :2]) < margin) & (pts[:, 2] < face.top_z + OWN_RISE)


def tallest_neighbour(face: Face3D, obstacles: np.ndarray) -> float:
    """The top (m) of the tallest thing around ``face`` (0: none), which its object clears when lifted.

    Why ``RIM_MARGIN``, not ``OWN_MARGIN``: a detected lid's outline falls a few millimetres inside the real
    rim, and depth smears at edges, so the rim's points counted as a neighbour as tall as the object itself;
    its lift then went its own height higher, past the arm's reach over the far side of the table.
    """
    others = obstacles[~_own(face, obstacles, RIM_MARGIN), 2]
    return float(others.max()) if len(others) else 0.0


def outside_distance(convex_xy: np.ndarray, pts_xy: np.ndarray) -> np.ndarray:
    """How far each point lies outside a convex polygon, as the largest distance beyond one of its edge
    lines (0 or less inside; beyond a corner it is the mitred, not the round, distance)."""
    poly = np.asarray(convex_xy, dtype=np.float64)
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / np.maximum(np.linalg.norm(edges, axis=1, keepdims=True),
                                                                          1e-12)
    inward = np.einsum("kd,kd->k", poly.mean(axis=0) - poly, normals) > 0
    normals[inward] *= -1  # point them outward, whatever the polygon's orientation
    if not len(pts_xy):
        return np.zeros(0)
    return np.max(np.einsum("pkd,kd->pk", pts_xy[:, None, :] - poly[None], normals), axis=1)


def _part_distance(pts_ab: np.ndarray, centre_ab, half_ab) -> np.ndarray:
    """How far (m) each point lies outside an axis-aligned rectangle in the gripper's (a, b) frame (< 0: inside)."""
    d = np.abs(pts_ab - np.asarray(centre_ab)) - np.asarray(half_ab)
    return np.max(d, axis=1)


def grasp_room(cell: Cell, face: Face3D, obstacles: np.ndarray, yaw: float, opening: float,
               offset: float = 0.0, max_grip: float = np.inf) -> tuple[float, float]:
    """(fingertip height, clearance) of a top-down grasp of ``face`` closing along ``yaw``, its centre
    ``offset`` m from the face's centre across the closing direction (along a box's long side).

    The tips go ``DEPTH_FRACTION`` of the way down from the top to whatever lies under the finger pads
    (the table, the box a box stands on, a neighbour's top), at most ``max_grip`` below the top, stopping
    5 mm above it and no closer than ``MIN_TIP_HEIGHT`` to the table; the clearance is the smallest distance from a pad, the palm or the
    wrist to an obstacle point higher than that part's bottom (capped at ``ENOUGH_CLEARANCE``; negative:
    it would hit something). Clearance -1 when the pads would grip less than ``MIN_GRIP`` of the object.
    """
    g = cell.gripper
    width, thick, length = g.pad_size
    along = np.array([np.cos(yaw), np.sin(yaw)])      # the closing direction
    across = np.array([-along[1], along[0]])
    c = face.centre_world[:2] + offset * across
    rel = obstacles[:, :2] - c
    ab = np.stack([rel @ along, rel @ across], axis=1)
    z = obstacles[:, 2]
    pads = [((s * (opening / 2 + thick / 2), 0.0), (thick / 2, width / 2)) for s in (1, -1)]
    under = np.concatenate([z[_part_distance(ab, ctr, half) <= 0] for ctr, half in pads] + [np.zeros(1)])
    floor = float(under.max())
    height = face.top_z - floor
    grip = np.clip(DEPTH_FRACTION * height, MIN_GRIP, min(g.finger_length - 0.015, max_grip))
    tip_z = max(face.top_z - grip, floor + 0.005, MIN_TIP_HEIGHT)
    if face.top_z - tip_z < MIN_GRIP - 1e-9:
        return tip_z, -1.0
    parts = pads + [((0.0, 0.0), (g.palm_size[1] / 2, g.palm_size[0] / 2)),
                    ((0.0, 0.0), (WRIST_HALF_SIZE, WRIST_HALF_SIZE))]
    bottoms = [tip_z, tip_z, tip_z + length, tip_z + length + g.palm_size[2]]
    free = ENOUGH_CLEARANCE
    for (ctr, half), bottom in zip(parts, bottoms):
        above = z > bottom
        if np.any(above):
            free = min(free, float(np.min(_part_distance(ab[above], ctr, half))))
    return tip_z, free


def grasp_offsets(face: Face3D, pad_width: float) -> list[float]:
    """Where along a box's long side the fingers may close (m from the centre), nearest the centre first.

    Why: a palm 17 cm long over a box that stands beside a taller neighbour may clear it only off-centre; the
    pads stay on the face and within ``MAX_OFFSET_SHARE`` of its half-length of the centre, so the grip's
    torque about the pads stays small. A cylinder is grasped through its axis only.
    """
    if face.seen.shape == "ellipse":
        return [0.0]
    reach = min(MAX_OFFSET_SHARE * face.length / 2, face.length / 2 - pad_width / 2)
    steps = [k * reach / OFFSET_STEPS for k in range(1, OFFSET_STEPS + 1)] if reach > 0 else []
    return [0.0] + [s * d for d in steps for s in (1, -1)]


def plan_grasp(cell: Cell, face: Face3D, heights: HeightMap) -> GraspPlan | str:
    """The best reachable top-down grasp of ``face`` among what ``heights`` shows around it; "unreachable" when
    none has IK solutions the gripper spans, "blocked" when each one that has would hit a neighbour.

    Candidates (yaw, offset, and the usual grip or a ``SHALLOW_GRIP`` one) are ranked clear ones first
    (``MIN_CLEARANCE``), then by nearness to the face centre (off-centre only when no grasp through the centre
    is clear: the grip holds best there), then by clearance (up to ``ENOUGH_CLEARANCE``), the usual grip before
    the shallow one, then by how far the arm turns from its rest posture. Why a shallow grip: in a pile the
    depth shows the tops, not what lies under an overhang (a box lying across two others), and the deeper the
    fingers go beside such a box, the more of that hidden room they need. IK is solved
    best-ranked first, a solution whose pads, palm or wrist links (:func:`arm_clearance`) would hit something,
    is dropped, the pre-grasp and the lift are raised until the approach from the home posture and the carry
    back to it pass over what the depth shows (:func:`clear_way`), and the first rank with a solution left is
    the plan.
    """
    g = cell.gripper
    if face.width > g.stroke - 0.01:
        return "unreachable"  # wider than the gripper opens
    opening = min(g.stroke, face.width + 2 * OPENING_MARGIN)
    obstacles = heights.around(face)
    tallest_other = tallest_neighbour(face, obstacles)
    pre_z = max(face.top_z, tallest_other) + PRE_GRASP_HEIGHT
    if face.seen.shape == "ellipse":
        yaws = [2 * np.pi * k / CYLINDER_YAWS for k in range(CYLINDER_YAWS)]
    else:
        turns = 4 if face.length - face.width < 0.05 * face.length else 2
        yaws = [face.short_axis_yaw + k * 2 * np.pi / turns for k in range(turns)]
    candidates = {}
    for offset in grasp_offsets(face, g.pad_size[0]):
        for yaw in yaws:
            usual = grasp_room(cell, face, obstacles, yaw, opening, offset)
            shallow = grasp_room(cell, face, obstacles, yaw, opening, offset, SHALLOW_GRIP)
            for shallower, (tip_z, free) in enumerate([usual] + ([shallow] if shallow[0] > usual[0] else [])):
                rank = (free >= MIN_CLEARANCE, -abs(offset), min(free, ENOUGH_CLEARANCE), -shallower)
                candidates.setdefault(rank, []).append((yaw, offset, tip_z, free))
    carried_past = heights.points[~_own(face, heights.points, RIM_MARGIN)]  # less its own rim, as to the lift
    reach = float(np.hypot(face.length, face.width) / 2)  # the carried object fills this circle about its centre
    blocked = False
    for rank in sorted(candidates, reverse=True):
        solved = []
        for yaw, offset, tip_z, free in candidates[rank]:
            lift_z = tip_z + max(LIFT_HEIGHT, tallest_other + 0.05)  # the object's bottom clears its neighbours
            centre = face.centre_world[:2] + offset * np.array([-np.sin(yaw), np.cos(yaw)])
            T = top_down_tcp(np.array([*centre, tip_z]), yaw)
            approach = clear_way(cell, T, pre_z, HOME_Q, heights.points, GRIPPER_REACH, 0.0, to_home=False)
            q_grasp = None if isinstance(approach, str) else cell.solve_ik(T, approach[1])
            carried = reach + float(np.hypot(*(centre - face.centre_world[:2])))  # about the TCP, off-centre too
            lifted = ("unreachable" if q_grasp is None else  # the carried object hangs from the grip to the table
                      clear_way(cell, T, lift_z, q_grasp, carried_past, carried, tip_z, to_home=True))
            if approach == "unreachable" or lifted == "unreachable":
                continue
            free = min(free, arm_clearance(q_grasp, obstacles))
            if free < 0 or "blocked" in (approach, lifted):
                blocked = True
                continue
            (pre, q_pre), (lift_z, q_lift) = approach, lifted
            solved.append((float(np.sum(np.abs(q_pre - HOME_Q))),
                           GraspPlan(face, float(yaw), float(opening), T, float(pre), float(lift_z), float(free),
                                     q_pre, q_grasp, q_lift)))
        if solved:
            return min(solved, key=lambda s: s[0])[1]
    return "blocked" if blocked else "unreachable"


def _raise_for_way(cell: Cell, q_from: np.ndarray, q_to: np.ndarray, points: np.ndarray, reach: float,
                   hang: float, movable_end: int) -> float:
    """How far (m) to raise one end (``movable_end`` 0: the start, 1: the end) of the joint-space move from
    ``q_from`` to ``q_to`` for what hangs ``hang`` below the TCP, within ``reach`` of it, to pass
    ``CARRY_MARGIN`` above ``points``; 0 when it does. Along the move the TCP's height follows a raised end by
    about the share of the way it is from the other end."""
    way = tcp_path(cell, q_from, q_to)
    ts = np.linspace(0.0, 1.0, len(way))
    keep = slice(1, None) if movable_end else slice(None, -1)  # not the fixed end: the home posture, high up
    way, ts = way[keep], ts[keep]
    points = points[points[:, 2] > way[:, 2].min() - hang - CARRY_MARGIN]  # only these can be in the way
    raise_by = 0.0
    for t, tcp in zip(ts, way):
        near = points[np.hypot(*(points[:, :2] - tcp[:2]).T) < reach + CARRY_MARGIN]
        if len(near):
            deficit = float(near[:, 2].max()) + CARRY_MARGIN - (tcp[2] - hang)
            raise_by = max(raise_by, deficit / (t if movable_end else 1.0 - t))
    return raise_by


def clear_way(cell: Cell, T: np.ndarray, z: float, q_ref: np.ndarray, points: np.ndarray, reach: float,
              hang: float, to_home: bool) -> tuple[float, np.ndarray] | str:
    """(height, joint angles) of the TCP above ``T`` from which the joint-space move to the home posture
    (``to_home``: the carry) or from it (the approach) passes clear of ``points`` (:func:`_raise_for_way`);
    "unreachable" when ``z`` itself is out of reach, "blocked" when no height in reach is clear.

    Why: those moves are arcs around the robot's base, while the lift and the pre-grasp height clear only what
    stands within 25 cm of the face; a can carried from the far corner swept through a tall box beside its
    way home.
    """
    for raised in range(4):
        q = cell.solve_ik(_at(T, z), q_ref)
        if q is None:
            return "blocked" if raised else "unreachable"
        raise_by = (_raise_for_way(cell, q, HOME_Q, points, reach, hang, 0) if to_home
                    else _raise_for_way(cell, HOME_Q, q, points, reach, hang, 1))
        if raise_by <= 0.0:
            return z, q
        z += raise_by + 0.005
    return "blocked"


def arm_clearance(q: np.ndarray, obstacles: np.ndarray) -> float:
    """The smallest distance (m) from the wrist links' cylinders (``ARM_LINKS``) at joint angles ``q`` to the
    obstacle points; negative: a point lies inside one. Why: beside a tall neighbour the wrist comes down to the
    height of its top, an arm's length from the gripper's own footprint."""
    if not len(obstacles):
        return np.inf
    return min(float(np.min(segment_distances(obstacles, p0, p1))) - radius
               for p0, p1, radius in ur5.link_capsules(q, ARM_LINKS))


def _at(T: np.ndarray, z: float) -> np.ndarray:
    T = T.copy()
    T[2, 3] = z
    return T
