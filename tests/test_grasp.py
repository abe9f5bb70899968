"""Grasp cell: UR5 kinematics, IK, camera geometry, depth noise, perception, grasp pose and trials."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from grasp import cell as cl
from grasp import ik, motion, ur5
from grasp.camera import RGBD, noisy_depth, view_holes
from grasp.grasp_pose import locate_face, median_depth
from grasp.perception import Label, OraclePerception, Seen, capture_stream, group_detections, oracle_labels
from grasp.trials import Attempt, Recorder, run_single
from synthgen.geometry import angle_diff_deg, deproject_points, project_points, ray_plane_points
from grasp_fixtures import _cache, cell  # noqa: F401 (pytest fixtures)


@pytest.fixture(scope="module")
def objects():
    return {"can": cl.primitive_object("can", "cylinder", (0.033, 0.10)),
            "jar": cl.primitive_object("jar", "cylinder", (0.045, 0.08), (60, 160, 70)),
            "box": cl.primitive_object("box", "box", (0.15, 0.07, 0.09), (50, 60, 200))}


def test_forward_kinematics_is_the_dh_product_and_pybullet_agrees(cell):
    # At zero angles the UR5 flange sits at (a2 + a3, -(d4 + d6), d1 - d5) with its z axis along -y.
    T0 = ur5.forward_kinematics(np.zeros(6))
    np.testing.assert_allclose(T0[:3, 3], [-0.425 - 0.39225, -(0.10915 + 0.0823), 0.089159 - 0.09465], atol=1e-12)
    np.testing.assert_allclose(T0[:3, 2], [0, -1, 0], atol=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        cell.set_arm(q)
        np.testing.assert_allclose(cell.link_pose("tool0"), ur5.forward_kinematics(q), atol=1e-6)
        # every DH frame origin, by pybullet's link frames
        origins = ur5.joint_origins(q)
        for i in range(1, 6):
            np.testing.assert_allclose(cell.link_pose(f"link{i + 1}")[:3, 3], origins[i], atol=1e-6)
    cell.set_arm(cl.HOME_Q)


def test_ik_reaches_random_reachable_poses_within_2mm(cell):
    rng = np.random.default_rng(2)
    solved = 0
    while solved < 200:
        q = rng.uniform(ur5.Q_LOWER / 2, ur5.Q_UPPER / 2)
        q[2] = rng.uniform(-2.8, 2.8)
        if abs(np.sin(q[2])) < 0.3 or abs(np.sin(q[4])) < 0.3:
            continue  # near the elbow or wrist singularity two branches meet: "nearest" is ambiguous
        T = ur5.forward_kinematics(q)
        sols = ik.all_solutions(T)
        assert len(sols) >= 1
        for s in sols:
            dp, dr = ik.pose_error(ur5.forward_kinematics(s), T)
            assert dp < 2e-3 and dr < 1e-3
        # the solution nearest a perturbed posture is the posture itself (same branch)
        best = ik.solve(T, q + rng.normal(0, 0.02, 6), min_joint_height=-np.inf)
        np.testing.assert_allclose(best, q, atol=1e-6)
        solved += 1
    # top-down grasps over the work area, checked in pybullet
    for _ in range(10):
        xy = rng.uniform([0.35, -0.25], [0.65, 0.25])
        T = cl.top_down_tcp(np.array([*xy, rng.uniform(0.02, 0.25)]), rng.uniform(-np.pi, np.pi))
        q = cell.solve_ik(T, cl.HOME_Q)
        assert q is not None
        cell.set_arm(q)
        assert np.linalg.norm(cell.tcp_pose()[:3, 3] - T[:3, 3]) < 2e-3
        assert ik.pose_error(cell.tcp_pose(), T)[1] < 1e-3
    assert ik.solve(cl.top_down_tcp(np.array([1.5, 0.0, 0.1]), 0.0), cl.HOME_Q) is None  # out of reach


def test_deprojection_round_trip_within_1mm(cell, objects):
    cell.reset()
    T = np.eye(4)
    T[:3, 3] = [0.52, 0.03, 0.0]
    cell.add_object(objects["box"], T)
    frame = cell.capture()
    top_z = 0.09
    cam = cell.camera
    pixels = np.array([[u, v] for u in range(0, cam.width, 7) for v in range(0, cam.height, 7)], float)
    pts = ray_plane_points(cam.K, cam.T_world_cam, pixels, top_z)  # the 3-D points those pixel centres see on the top plane
    on_box = (np.abs(pts[:, 0] - 0.52) < 0.07) & (np.abs(pts[:, 1] - 0.03) < 0.03)
    pts, pixels = pts[on_box], pixels[on_box]
    assert len(pts) > 20
    uv = project_points(cam.K, cam.T_cam_world, pts)
    np.testing.assert_allclose(uv, pixels, atol=1e-6)
    depth = frame.depth_m[pixels[:, 1].astype(int), pixels[:, 0].astype(int)]
    back = deproject_points(cam.K, cam.T_world_cam, uv, depth)
    assert np.max(np.linalg.norm(back - pts, axis=1)) < 1e-3


def test_zed_depth_error_grows_with_distance_squared_and_glossy_tops_have_holes(cell):
    depth = np.zeros((cell.camera.height, cell.camera.width), np.float32)
    depth[:, : cell.camera.width // 2] = 0.5
    depth[:, cell.camera.width // 2:] = 1.0
    frame = RGBD(np.zeros((*depth.shape, 3), np.uint8), depth, np.zeros(depth.shape, np.int32))
    rng = np.random.default_rng(3)
    errs = [noisy_depth(frame, cell.camera, "zed", rng) - depth for _ in range(4)]
    near = np.concatenate([e[:, 20:300][(e[:, 20:300] > -1)] for e in errs])
    far = np.concatenate([e[:, 380:650][(e[:, 380:650] > -1)] for e in errs])
    ratio = np.std(far[np.abs(far) < 0.5]) / np.std(near[np.abs(near) < 0.5])
    assert 3.0 < ratio < 5.0  # (1.0 / 0.5)^2 = 4
    assert np.array_equal(noisy_depth(frame, cell.camera, "none", rng), depth)
    # A flat glossy face mirroring the light into the camera loses its depth; a matte one keeps it.
    from grasp.camera import CellLighting

    cam = cell.camera
    centre = ray_plane_points(cam.K, cam.T_world_cam, [[cam.cx, cam.cy]], 0.1)[0]  # the plane point at the image centre
    to_eye = (cam.position_world - centre) / np.linalg.norm(cam.position_world - centre)
    mirror = CellLighting(toward_light_world=tuple(np.array([-1, -1, 1]) * to_eye))  # its mirror about +z
    flat = np.full(depth.shape, 0.0, np.float32)
    uv = np.array([[u, v] for v in range(cam.height) for u in range(cam.width)], float)
    flat[:] = (cam.T_cam_world[:3, :3] @ ray_plane_points(cam.K, cam.T_world_cam, uv, 0.1).T + cam.T_cam_world[:3, 3:4])[2].reshape(depth.shape)
    body = np.full(depth.shape, 7, np.int32)
    glossy = noisy_depth(RGBD(frame.rgb, flat, body), cam, "zed", rng, frozenset({7}), mirror)
    matte = noisy_depth(RGBD(frame.rgb, flat, body), cam, "zed", rng, frozenset(), mirror)
    u, v = int(cam.cx), int(cam.cy)
    assert (glossy[v - 10:v + 11, u - 10:u + 11] == 0).mean() > 0.95  # the highlight is a hole...
    assert (glossy[:, :40] == 0).mean() < 0.05  # ...the rest of the face, away from it, is not
    assert (matte[v - 10:v + 11, u - 10:u + 11] == 0).mean() < 0.05
    # A stream's frames share the view's holes, computed once: the same frames as computed per frame
    half = RGBD(frame.rgb, np.where(np.arange(cam.width) < 300, flat, depth), body)
    holes = view_holes(half, cam, frozenset({7}), mirror)
    once, each = np.random.default_rng(4), np.random.default_rng(4)
    for _ in range(2):
        np.testing.assert_array_equal(noisy_depth(half, cam, "zed", once, frozenset({7}), mirror, holes=holes),
                                      noisy_depth(half, cam, "zed", each, frozenset({7}), mirror))


def test_grouping_takes_the_median_and_drops_rare_detections():
    base = np.array([300.0, 200.0, 60.0, 30.0, 89.0])
    frames = []
    for k in range(10):
        r = base + np.array([k % 3 - 1, 0.0, 0.0, 0.0, 0.0])
        r[4] = 89.0 + (k % 3) * 1.0 - 1.0  # angles straddle the +-90 wrap: 88, 89, 90 (= -90)
        labels = [Label("rectangle", r, 0.9)]
        if k == 0:
            labels.append(Label("ellipse", np.array([50.0, 50.0, 20, 20, 0]), 0.4))  # a one-frame ghost
        frames.append(labels)
    seen = group_detections(frames)
    assert len(seen) == 1 and seen[0].frames == 10
    np.testing.assert_allclose(seen[0].rbox[:4], base[:4], atol=1e-9)
    assert abs(((seen[0].rbox[4] - 89.0) + 90) % 180 - 90) < 1e-9


def test_face_location_is_robust_to_depth_holes(cell, objects):
    cell.reset()
    T = np.eye(4)
    T[:3, 3] = [0.48, -0.06, 0.0]
    uid = cell.add_object(objects["can"], T)
    stream = capture_stream(cell, "none", np.random.default_rng(4))
    (label,) = oracle_labels(cell, stream.truth).values()
    rng = np.random.default_rng(5)
    holed = tuple(np.where(rng.random(d.shape) < 0.6, 0.0, d).astype(np.float32) for d in stream.depth_m)
    face = locate_face(cell.camera, Seen(label.shape, label.rbox, 1.0, 10), holed, median_depth(holed))
    assert np.linalg.norm(face.centre_world - [0.48, -0.06, 0.10]) < 2e-3
    assert abs(face.width - 0.066) < 2e-3
    assert uid in cell.placed


def test_depth_refit_corrects_a_detection_rotated_20_degrees(cell, objects):
    # A box turned 35 deg; the "detection" is its true rbox turned 20 deg and 20 % short along one side.
    # The top face refit from depth must give the true closing direction, centre and width back.
    cell.reset()
    yaw = np.radians(35.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = [0.50, 0.05, 0.0]
    cell.add_object(objects["box"], T)  # 0.15 x 0.07 x 0.09 m
    stream = capture_stream(cell, "none", np.random.default_rng(6), colour_frames=1)
    (label,) = oracle_labels(cell, stream.truth).values()
    median_m = median_depth(stream.depth_m)
    for error_deg in (20.0, -20.0):
        rbox = label.rbox + [0, 0, -0.2 * label.rbox[2], 0, error_deg]
        face = locate_face(cell.camera, Seen("rectangle", rbox, 1.0, 10), stream.depth_m, median_m)
        assert abs(angle_diff_deg(np.degrees(face.short_axis_yaw), 35.0 + 90.0)) < 2.0
        assert np.linalg.norm(face.centre_world - [0.50, 0.05, 0.09]) < 3e-3
        assert abs(face.width - 0.07) < 5e-3 and abs(face.length - 0.15) < 5e-3
        kept = locate_face(cell.camera, Seen("rectangle", rbox, 1.0, 10), stream.depth_m, median_m, refit=False)
        assert abs(abs(angle_diff_deg(np.degrees(kept.short_axis_yaw), 35.0 + 90.0)) - 20.0) < 4.0  # as detected


def test_scripted_grasp_of_a_known_cylinder_succeeds(cell, objects):
    cell.reset()
    T = np.eye(4)
    T[:3, 3] = [0.50, 0.10, 0.0]
    uid = cell.add_object(objects["can"], T)
    cell.settle(0.2)
    log = motion.ContactLog(allowed={uid})
    grasp = cl.top_down_tcp(np.array([0.50, 0.10, 0.05]), 0.3)
    pre, lift = grasp.copy(), grasp.copy()
    pre[2, 3] += 0.12
    lift[2, 3] += 0.20
    cell.command_gripper(0.11)
    motion.move_joints(cell, cell.solve_ik(pre, cl.HOME_Q), log, "approach")
    assert motion.move_linear(cell, grasp, log, "descend")
    opening = motion.close_gripper(cell, log)
    assert abs(opening - 0.066) < 3e-3  # the fingers stopped on the can
    assert motion.move_linear(cell, lift, log, "lift")
    motion.move_joints(cell, cl.HOME_Q, log, "carry")
    cell.settle(0.3)
    assert not log.collided()
    T_tcp_obj = np.linalg.inv(cell.tcp_pose()) @ cell.object_pose(uid)
    assert cell.object_pose(uid)[2, 3] > 0.2
    assert np.linalg.norm(T_tcp_obj[:2, 3]) < 5e-3  # still centred between the fingers


def test_oracle_trials_on_three_objects_succeed(cell, objects):
    results = [run_single(cell, obj, [0, k], OraclePerception(), "none", Recorder(None))[0]
               for k, obj in enumerate(objects.values())]
    assert [a.success for a in results] == [True, True, True], results
    assert all(a.position_error_mm < 3.0 for a in results)
    assert results[2].yaw_error_deg < 3.0  # the box closed across its shorter side


def _without_wall(a: Attempt) -> dict:
    d = a.to_json()
    d.pop("wall_s")
    return d


def test_seeded_trials_repeat_exactly(objects):
    """A trial depends on its seed alone: not on the cell's history (so resumed runs match)."""
    fresh = cl.Cell()
    (first,) = run_single(fresh, objects["box"], [7, 1], OraclePerception(), "zed", Recorder(None))
    fresh.close()
    used = cl.Cell()
    (other,) = run_single(used, objects["jar"], [8, 1], OraclePerception(), "zed", Recorder(None))
    (again,) = run_single(used, objects["box"], [7, 1], OraclePerception(), "zed", Recorder(None))
    used.close()
    assert _without_wall(again) == _without_wall(first)
    assert first.position_error_mm != other.position_error_mm


def test_concave_mesh_is_decomposed_and_convex_one_is_not():
    wall = trimesh.creation.annulus(r_min=0.034, r_max=0.04, height=0.10)
    wall.apply_translation([0, 0, 0.05])
    base = trimesh.creation.cylinder(0.04, 0.006)
    base.apply_translation([0, 0, 0.003])
    cup = trimesh.util.concatenate([wall, base])
    assert cl.is_concave(cup, cup.convex_hull)
    can = trimesh.creation.cylinder(0.04, 0.10)
    assert not cl.is_concave(can, can.convex_hull)


def test_median_depth_is_nanmedian_over_the_frames_of_valid_depth():
    rng = np.random.default_rng(5)
    for n_frames in (10, 5, 2, 1):  # even and odd counts of valid frames at a pixel, and none
        depths = tuple(np.where(rng.random((30, 40)) < 0.3, 0.0, rng.uniform(0.4, 0.9, (30, 40))).astype(np.float32)
                       for _ in range(n_frames))
        depths[0][:3, :3] = 0.0
        for d in depths:
            d[:2, :2] = 0.0  # no frame has depth there
        stack = np.stack(depths).astype(np.float64)
        stack[stack <= 0] = np.nan
        with pytest.warns(RuntimeWarning):
            expected = np.nanmedian(stack, axis=0)
        np.testing.assert_array_equal(median_depth(depths), expected)
