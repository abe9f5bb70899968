"""Dense clutter and the realistic cell: packed, stacked and leaning layouts settled by pybullet, a planner
that takes what is free first and keeps the fingers off touching neighbours, table photos and distractors."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from grasp import cell as cl
from grasp.clutter import footprint
from grasp.grasp_pose import (CARRY_MARGIN, LIFT_HEIGHT, MIN_CLEARANCE, MIN_REFIT_SHARE, OPENING_MARGIN, SHALLOW_GRIP,
                              HeightMap, arm_clearance, grasp_room, locate_face, median_depth, plan_grasp,
                              tallest_neighbour)
from grasp.motion import tcp_path
from grasp.perception import (Label, OraclePerception, Seen, capture_stream, face_polygon_px, oracle_labels,
                              polygon_mask)
from grasp.scenery import Scenery, distractor_meshes
from grasp.trials import Recorder, _aimed_at, attempt_pick, populate, still_look
from synthgen.dataset.backgrounds import BackgroundSet
from synthgen.geometry import polygon_to_rbox, project_points, rbox_to_polygon
from grasp_fixtures import _cache, cell  # noqa: F401 (pytest fixtures)

REAL_BACKGROUNDS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "backgrounds-real"


@pytest.fixture(scope="module")
def objects():
    return [cl.primitive_object("can", "cylinder", (0.033, 0.10)),
            cl.primitive_object("tin", "cylinder", (0.042, 0.05), (60, 160, 70)),
            cl.primitive_object("big", "box", (0.16, 0.10, 0.06), (50, 60, 200)),
            cl.primitive_object("small", "box", (0.12, 0.07, 0.04), (200, 160, 40))]


def _contacts(cell, a, b) -> bool:
    return bool(cell.client.getContactPoints(bodyA=a, bodyB=b))


def test_dense_layouts_touch_stack_and_rest_in_view(cell, objects):
    touching = stacked = 0
    for seed in range(4):
        uids = populate(cell, objects, np.random.default_rng([seed, 1, 0]), clutter=True)
        poses = {u: cell.object_pose(u) for u in uids}
        for u in uids:  # at rest, upright, the top face in the camera's image
            assert np.linalg.norm(cell.client.getBaseVelocity(u)[0]) < 0.01
            assert cl.top_face(cell.placed[u].obj.primitive, poses[u]) is not None
        assert len(oracle_labels(cell, cell.capture())) >= 3  # at most one hidden under another
        pairs = [(a, b) for i, a in enumerate(uids) for b in uids[i + 1:] if _contacts(cell, a, b)]
        touching += bool(pairs)
        small = uids[3]
        stacked += poses[small][2, 3] > 0.05 and _contacts(cell, small, uids[2])  # the small box on the big one
    assert touching >= 3 and stacked >= 1


def _place(cell, obj, xy, yaw=0.0):
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = [*xy, 0.0]
    return cell.add_object(obj, T)


def test_planner_keeps_the_fingers_off_a_touching_taller_neighbour(cell):
    low = cl.primitive_object("low", "box", (0.15, 0.07, 0.06), (40, 60, 200))
    tall = cl.primitive_object("tall", "box", (0.15, 0.07, 0.11), (200, 60, 40))
    cell.reset()
    a = _place(cell, low, (0.50, 0.035))
    b = _place(cell, tall, (0.50, -0.0355))  # long sides touching: y in [-0.071, 0] and [0, 0.07]
    cell.settle(0.3)
    stream = capture_stream(cell, "none", np.random.default_rng(0), colour_frames=1)
    labels = oracle_labels(cell, stream.truth)
    median_m = median_depth(stream.depth_m)
    heights = HeightMap.from_depth(cell.camera, median_m)
    face = {u: locate_face(cell.camera, Seen(lab.shape, lab.rbox, 1.0, 10), stream.depth_m, median_m)
            for u, lab in labels.items()}
    # The low box's top is refit as itself: the tall box's wall, crossing its height in a thin band, is not part of it.
    assert abs(face[a].width - 0.07) < 4e-3 and abs(face[a].length - 0.15) < 6e-3
    # Closing across the low box puts a finger on the tall box's side: nowhere to go.
    for yaw in (face[a].short_axis_yaw, face[a].short_axis_yaw + np.pi):
        assert grasp_room(cell, face[a], heights.around(face[a]), yaw, face[a].width + 0.04)[1] < 0
    assert plan_grasp(cell, face[a], heights) == "blocked"  # off-centre too: the neighbour runs its whole length
    # The tall box's finger on the low side stops above the low box's top, and still holds 2.5 cm of it.
    plan = plan_grasp(cell, face[b], heights)
    assert not isinstance(plan, str) and plan.clearance >= 0
    assert 0.065 <= plan.T_world_tcp[2, 3] <= 0.11 - 0.015
    first = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(1), Recorder(None), "clutter", 0,
                         "box", 0)
    assert first.success and first.object == "tall", first
    second = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(2), Recorder(None), "clutter", 0,
                          "box", 1)
    assert second.success and second.object == "low", second


@pytest.mark.skipif(not REAL_BACKGROUNDS.is_dir(), reason="../shared/data/backgrounds-real is not on this machine")
def test_table_of_captured_photos_with_distractors(cell, objects):
    populate(cell, objects[:1], np.random.default_rng([0, 5]), clutter=False)
    plain = cell.capture()
    plain_colour = plain.rgb[plain.body_id == cell.table].mean(axis=0)  # the old brown table
    scenery = Scenery.make(REAL_BACKGROUNDS)
    views, colours = [], []
    for seed in (0, 1):
        uids = populate(cell, objects[:2], np.random.default_rng([seed, 5]), clutter=False, scenery=scenery)
        assert 1 <= len(cell.distractors) <= 3 and len(cell.placed) == 1
        frame = cell.capture()
        mat = frame.body_id == cell.mat
        assert mat.mean() > 0.8  # the photo covers the view
        colours.append(frame.rgb[mat].mean(axis=0))
        assert np.abs(colours[-1] - plain_colour).max() > 10
        labels = oracle_labels(cell, frame)
        assert set(labels) == set(uids)  # distractors are never labelled
        for d in cell.distractors:  # standing clear of the object
            T = cell.object_pose(uids[0])
            own = footprint(cell.placed[uids[0]].obj.primitive, T)
            assert np.min(np.linalg.norm(own - cell.client.getBasePositionAndOrientation(d)[0][:2], axis=1)) > 0.02
        views.append(frame.rgb)
    assert np.abs(views[0].astype(int) - views[1]).mean() > 10 and np.abs(colours[0] - colours[1]).max() > 10
    assert BackgroundSet.scan(REAL_BACKGROUNDS).paths  # the photos the table was drawn from


def test_no_distractor_is_round_as_a_ball_that_the_datasets_label_an_ellipse():
    for name, mesh in distractor_meshes().items():  # a ball: equal extents, every vertex one radius from the centre
        extents = mesh.bounding_box.extents
        r = np.linalg.norm(mesh.vertices - mesh.bounding_box.centroid, axis=1)
        assert np.ptp(extents) > 0.1 * extents.max() or np.std(r) > 0.1 * np.mean(r), name


def test_a_slid_object_is_tracked_and_counted_at_rest_only_once_it_stops(cell):
    from grasp.feed import Watcher
    from grasp.perception import face_outline_px

    box = cl.primitive_object("slider", "box", (0.12, 0.07, 0.05), (200, 60, 40))
    cell.reset()
    uid = _place(cell, box, (0.42, -0.15))
    cell.client.resetBaseVelocity(uid, [0.35, 0.9, 0.0], [0, 0, 0])  # pushed across the table
    watcher = Watcher(OraclePerception(), "zed", np.random.default_rng(3))
    moving, ids = [], set()
    for _ in range(30):
        watcher.frame(cell)
        speed = np.linalg.norm(cell.client.getBaseVelocity(uid)[0])
        ids |= {t.track_id for t in watcher.tracked}
        moving.append((speed, watcher.at_rest()))
    assert moving[0][0] > 0.3 and not moving[0][1]           # it moves: nothing to grasp yet
    assert all(not seen for speed, seen in moving if speed > 0.02)
    (seen,) = moving[-1][1]                                   # at rest: one face, where it stopped
    truth = face_outline_px(cell, cl.top_face(box.primitive, cell.object_pose(uid)), cell.object_pose(uid))[1]
    assert np.linalg.norm(seen.rbox[:2] - truth[:2]) < 2.0 and len(ids) <= 2


def test_a_leaning_box_top_is_refit_on_its_tilted_plane(cell):
    from scipy.spatial.transform import Rotation

    from synthgen.geometry import angle_diff_deg

    box = cl.primitive_object("leaner", "box", (0.15, 0.07, 0.05), (40, 160, 90))
    cell.reset()
    T = np.eye(4)  # long axis along world y, tilted 18 deg about x (its short axis): one end up
    T[:3, :3] = Rotation.from_euler("zx", [90.0, 18.0], degrees=True).as_matrix()
    T[:3, 3] = [0.50, 0.0, 0.03]
    uid = cell.add_object(box, T)  # posed, not simulated: the capture sees it as placed
    stream = capture_stream(cell, "none", np.random.default_rng(0), colour_frames=1)
    (label,) = oracle_labels(cell, stream.truth).values()
    face = locate_face(cell.camera, Seen("rectangle", label.rbox, 1.0, 10), stream.depth_m,
                       median_depth(stream.depth_m))
    assert abs(angle_diff_deg(np.degrees(face.short_axis_yaw), 0.0)) < 3.0  # across the 7 cm side, not along
    assert abs(face.width - 0.07) < 5e-3 and abs(face.length - 0.15 * np.cos(np.radians(18))) < 8e-3
    top = cell.object_pose(uid)[:3, :3] @ [0, 0, 0.05] + cell.object_pose(uid)[:3, 3]
    assert np.linalg.norm(face.centre_world[:2] - top[:2]) < 4e-3


def _seen_exactly(cell, uid):
    """Object ``uid``'s top face located from one noise-free look (its oracle label), and the look's heights."""
    stream = capture_stream(cell, "none", np.random.default_rng(0), colour_frames=1)
    median_m = median_depth(stream.depth_m)
    label = oracle_labels(cell, stream.truth)[uid]
    face = locate_face(cell.camera, Seen(label.shape, label.rbox, 1.0, 10), stream.depth_m, median_m)
    return face, HeightMap.from_depth(cell.camera, median_m)


def test_a_box_beside_a_tall_neighbour_near_one_end_is_grasped_off_centre(cell):
    # A box 16 cm long; a cylinder too wide to grasp stands beside its long side, 10 cm from its centre. The
    # palm (17 cm along the closing direction) over the box's centre would hit the cylinder; 4 cm off-centre,
    # away from it, it clears, and the box is delivered.
    box = cl.primitive_object("box", "box", (0.16, 0.07, 0.06), (50, 60, 200))
    drum = cl.primitive_object("drum", "cylinder", (0.075, 0.20), (200, 60, 40))
    cell.reset()
    b = _place(cell, box, (0.50, 0.0))
    _place(cell, drum, (0.60, 0.115))
    cell.settle(0.3)
    face, heights = _seen_exactly(cell, b)
    centred = grasp_room(cell, face, heights.around(face), face.short_axis_yaw, face.width + 0.04)[1]
    assert centred < 0
    plan = plan_grasp(cell, face, heights)
    assert not isinstance(plan, str) and plan.clearance >= MIN_CLEARANCE
    offset = plan.T_world_tcp[:2, 3] - face.centre_world[:2]
    assert offset[0] < -0.015 and abs(offset[1]) < 3e-3  # along the long side, away from the cylinder
    picked = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(1), Recorder(None), "clutter", 0,
                          "box", 0)
    assert picked.success and picked.object == "box", picked


def test_a_detection_spilling_over_a_side_face_is_refit_to_the_narrow_top(cell):
    # A box standing on its long narrow side: its top is 5 cm x 16 cm, 12 cm above the table. A detection that
    # boxes the top together with the side face below it and the table behind is over twice the top; the depth
    # shows the top whole and the side at other heights, so the refit is the top, not a fragment to discard.
    slab = cl.primitive_object("slab", "box", (0.16, 0.05, 0.12), (200, 160, 40))
    cell.reset()
    _place(cell, slab, (0.50, 0.0), yaw=np.pi / 2)  # its long side faces the camera
    cell.settle(0.3)
    stream = capture_stream(cell, "none", np.random.default_rng(0), colour_frames=1)
    median_m = median_depth(stream.depth_m)
    (label,) = oracle_labels(cell, stream.truth).values()
    to_camera = project_points(cell.camera.K, np.linalg.inv(cell.camera.T_world_cam),
                               np.array([[0.50, 0.0, 0.12], [0.50, 0.0, 0.0]]))
    down = to_camera[1] - to_camera[0]  # image direction from the top down its side face
    spilled = np.vstack([rbox_to_polygon(label.rbox) + f * down for f in (0.7, -0.7)])  # the side, the table behind
    rbox = polygon_to_rbox(cv2.convexHull(spilled.astype(np.float32))[:, 0].astype(np.float64))
    seen = Seen("rectangle", rbox, 1.0, 10)
    kept = locate_face(cell.camera, seen, stream.depth_m, median_m, refit=False)
    assert kept.width * kept.length > 1.05 * 0.05 * 0.16 / MIN_REFIT_SHARE  # the detection: over twice the top
    face = locate_face(cell.camera, seen, stream.depth_m, median_m)
    assert abs(face.width - 0.05) < 5e-3 and abs(face.length - 0.16) < 8e-3
    assert np.linalg.norm(face.centre_world - [0.50, 0.0, 0.12]) < 4e-3


class _ScoredOracle(OraclePerception):
    """The oracle's faces with a detector's kind of score: boxes confident (0.9), cans under the threshold (0.3)."""

    name = "scored-oracle"

    def detections(self, cell, stream):
        return [[Label(lab.shape, lab.rbox, 0.9 if lab.shape == "rectangle" else 0.3) for lab in labels]
                for labels in super().detections(cell, stream)]

    def confident(self, label):
        return label.score >= 0.5


def test_a_face_under_the_threshold_is_grasped_only_when_no_confident_one_can_be(cell, objects):
    cell.reset()
    can = _place(cell, objects[0], (0.45, 0.12))
    box = _place(cell, objects[3], (0.55, -0.10))
    cell.settle(0.3)
    perception = _ScoredOracle()
    look = still_look(cell, perception, "none", np.random.default_rng(0))
    assert [s.shape for s in look.seen] == ["rectangle"] and [g.shape for g in look.guesses] == ["ellipse"]
    first = attempt_pick(cell, perception, "none", np.random.default_rng(1), Recorder(None), "clutter", 0, "mixed", 0)
    assert first.success and first.object == "small" and "guess" not in first.detail, first
    assert box not in cell.placed and can in cell.placed
    second = attempt_pick(cell, perception, "none", np.random.default_rng(2), Recorder(None), "clutter", 0, "mixed", 1)
    assert second.success and second.object == "can" and "a guess, score 0.30" in second.detail, second


def test_the_wrist_links_are_kept_off_a_tall_neighbour_on_the_robots_side(cell):
    # A short can with a tall box 2.5 cm behind it (toward the robot). Fingers, palm and the wrist housing above
    # it clear the box, but at the can's grasp the wrist links (link4, link5) come down to 23 cm, an arm's length
    # back from the gripper, inside the 23 cm box: the can has no grasp until the box is gone.
    can = cl.primitive_object("short", "cylinder", (0.04, 0.05), (60, 160, 70))
    tower = cl.primitive_object("tower", "box", (0.075, 0.07, 0.23), (200, 60, 40))
    cell.reset()
    c = _place(cell, can, (0.52, 0.10))
    t = _place(cell, tower, (0.52 - 0.04 - 0.025 - 0.0375, 0.10))
    cell.settle(0.3)
    face, heights = _seen_exactly(cell, c)
    obstacles = heights.around(face)
    yaw = np.pi / 2  # closing across the line to the box
    assert grasp_room(cell, face, obstacles, yaw, face.width + 0.04)[1] >= MIN_CLEARANCE
    T = cl.top_down_tcp(np.array([*face.centre_world[:2], face.top_z - 0.025]), yaw)
    q = cell.solve_ik(T, cl.HOME_Q)
    assert arm_clearance(q, obstacles) < 0
    cell.set_arm(q)  # pybullet agrees: link4 is inside the box there
    assert min(p[8] for p in cell.client.getClosestPoints(cell.robot, t, 0.05, linkIndexA=cell.link["link4"])) < 0
    cell.set_arm(cl.HOME_Q)
    assert plan_grasp(cell, face, heights) == "blocked"
    first = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(1), Recorder(None), "clutter", 0,
                         "mixed", 0)
    second = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(2), Recorder(None), "clutter", 0,
                          "mixed", 1)
    assert (first.object, second.object) == ("tower", "short") and first.success and second.success, (first, second)


def test_a_can_lying_on_its_side_is_the_object_a_grasp_of_its_middle_aims_at(cell):
    # A chip tube knocked over: no face points up, and its base centre, the mesh origin, is 12.5 cm from the
    # middle of the side a detector boxes; the grasp there is aimed at the tube, so touching it is no collision.
    tube = cl.primitive_object("tube", "cylinder", (0.0375, 0.25))
    cell.reset()
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # its axis along +x
    T[:3, 3] = [0.5 - 0.125, 0.0, 0.0375]
    uid = cell.add_object(tube, T)
    cell.settle(0.3)
    assert cl.top_face(tube.primitive, cell.object_pose(uid)) is None
    plan = SimpleNamespace(face=SimpleNamespace(centre_world=np.array([0.5, 0.0, 0.075])))
    assert _aimed_at(cell, plan) == uid


def test_a_tall_cans_own_rim_is_no_neighbour_to_clear_so_the_far_corner_is_reached(cell):
    # A 25 cm tube in the table's far corner, its lid detected 20 % small (as a detector's ellipse and the
    # smeared depth of an edge give it). The rim's points outside the outline are the tube's own: counted as a
    # neighbour as tall as the tube, they lifted it another 30 cm, past the arm's reach there (0.475 m).
    tube = cl.primitive_object("tube", "cylinder", (0.0375, 0.25))
    cell.reset()
    uid = _place(cell, tube, (0.61, 0.19))
    cell.settle(0.3)
    stream = capture_stream(cell, "none", np.random.default_rng(0), colour_frames=1)
    median_m = median_depth(stream.depth_m)
    rbox = np.array(oracle_labels(cell, stream.truth)[uid].rbox, dtype=float)
    rbox[2:4] *= 0.8
    face = locate_face(cell.camera, Seen("ellipse", rbox, 1.0, 10), stream.depth_m, median_m)
    heights = HeightMap.from_depth(cell.camera, median_m)
    obstacles = heights.around(face)
    assert obstacles[:, 2].max() > 0.24  # the rim, outside the small outline
    assert tallest_neighbour(face, obstacles) < 0.01  # nothing but the table around it
    plan = plan_grasp(cell, face, heights)
    assert not isinstance(plan, str), plan
    assert plan.lift_height - plan.T_world_tcp[2, 3] == pytest.approx(LIFT_HEIGHT)


def test_a_grip_above_a_lower_neighbour_beside_the_fingers_is_preferred_to_the_usual_deeper_one(cell):
    # A box 10 cm tall and, 8 mm beyond where a finger's outer face comes down, a 6.5 cm box. The usual grip
    # (tips 5 cm down) passes its top within 8 mm; the shallow one (2.5 cm down) stays above it, 2 cm clear.
    target = cl.primitive_object("target", "box", (0.16, 0.07, 0.10), (50, 60, 200))
    low = cl.primitive_object("low", "box", (0.16, 0.07, 0.065), (200, 160, 40))
    cell.reset()
    t = _place(cell, target, (0.50, 0.0))
    _place(cell, low, (0.50, 0.035 + OPENING_MARGIN + cell.gripper.pad_size[1] + 0.008 + 0.035))
    cell.settle(0.3)
    face, heights = _seen_exactly(cell, t)
    usual = grasp_room(cell, face, heights.around(face), face.short_axis_yaw, face.width + 2 * OPENING_MARGIN)
    assert usual[0] == pytest.approx(0.05, abs=3e-3) and MIN_CLEARANCE <= usual[1] < 0.012
    plan = plan_grasp(cell, face, heights)
    assert not isinstance(plan, str) and plan.clearance >= 0.018
    assert plan.T_world_tcp[2, 3] == pytest.approx(face.top_z - SHALLOW_GRIP, abs=1e-6)
    picked = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(1), Recorder(None), "clutter", 0,
                          "box", 0)
    assert picked.success and picked.object == "target", picked


@pytest.mark.parametrize("size, xy", [((0.033, 0.10), (0.50, 0.0)), ((0.05, 0.07), (0.55, 0.10)),
                                      ((0.0375, 0.25), (0.60, 0.18))])
def test_a_lid_with_no_depth_is_located_from_its_cans_wall(cell, size, xy):
    # A glossy lid mirrors the light into the lens: no depth anywhere on it (here: removed, with a margin);
    # the wall below it still has depth, and the cylinder through it gives the lid's height and centre.
    can = cl.primitive_object("can", "cylinder", size)
    cell.reset()
    uid = _place(cell, can, xy)
    cell.settle(0.3)
    stream = capture_stream(cell, "zed", np.random.default_rng(0), colour_frames=1)
    rbox = np.array(oracle_labels(cell, stream.truth)[uid].rbox, dtype=float)
    seen = Seen("ellipse", rbox, 1.0, 10)
    lid = polygon_mask(stream.depth_m[0].shape, face_polygon_px(Seen("ellipse", rbox * [1, 1, 1.1, 1.1, 1], 1.0, 10)))
    depths = tuple(np.where(lid, 0.0, d) for d in stream.depth_m)
    face = locate_face(cell.camera, seen, depths, median_depth(depths))
    top = cell.object_pose(uid)[:3, 3] + [0.0, 0.0, size[1]]
    assert face is not None and np.linalg.norm(face.centre_world - top) < 4e-3, (face, top)
    assert abs(face.width - 2 * size[0]) < 4e-3
    walled = polygon_mask(lid.shape, face_polygon_px(Seen("ellipse", rbox * [1, 1, 3, 3, 1], 1.0, 10)))
    bare = tuple(np.where(walled, 0.0, d) for d in stream.depth_m)  # no wall either: no height to be had
    assert locate_face(cell.camera, seen, bare, median_depth(bare)) is None


def test_the_approach_and_the_lift_clear_a_tall_block_beside_the_arms_way_home(cell):
    # A can in the table's far corner; a block 25 cm tall (too wide to grasp) stands 30 cm from it, beyond what
    # the pre-grasp height and the lift look at (25 cm), but on the arc the arm sweeps around its base between
    # the home posture and the can. The approach passes over the block, the lift goes high enough for the can's
    # bottom to pass over it on the way back, and nothing is touched.
    can = cl.primitive_object("can", "cylinder", (0.033, 0.10))
    block = cl.primitive_object("block", "box", (0.15, 0.15, 0.25), (200, 60, 40))
    cell.reset()
    c = _place(cell, can, (0.60, 0.18))
    _place(cell, block, (0.55, -0.20))
    cell.settle(0.3)
    face, heights = _seen_exactly(cell, c)
    plan = plan_grasp(cell, face, heights)
    assert not isinstance(plan, str), plan
    way = tcp_path(cell, plan.q_lift, cl.HOME_Q, 64)  # four times the planner's samples
    over = [p for p in way if abs(p[0] - 0.55) < 0.075 + 0.033 and abs(p[1] + 0.20) < 0.075 + 0.033]
    assert over  # the way does pass over the block
    hang = plan.T_world_tcp[2, 3]  # the can's bottom is this far below the TCP
    assert all(p[2] - hang > 0.25 + CARRY_MARGIN - 1e-3 for p in over), (over, hang)
    picked = attempt_pick(cell, OraclePerception(), "none", np.random.default_rng(1), Recorder(None), "clutter", 0,
                          "mixed", 0)
    assert picked.success and picked.object == "can", picked
