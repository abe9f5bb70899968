"""Scene mode: pybullet-settled objects on the table, their labels against the rendered faces, visibility
under occlusion by another object, shadows on the photo, determinism across workers, resume, the contact
sheet, and backdrops with a known camera or depth."""

from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from synthgen.cli import main
from synthgen.dataset import scene_mode, writer
from synthgen.dataset.backdrops import write_sidecars
from synthgen.dataset.backgrounds import demo_backgrounds
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.scene_mode import SUPERSAMPLE, SceneImageMaker, SceneItem, scene_labels
from synthgen.dataset.sheet import show
from synthgen.dataset.validate import validate
from synthgen.geometry import project_points
from synthgen.meshes.canonical import stable_poses
from synthgen.render.camera import make_camera
from synthgen.render.exactness import (BODY_RGB, MARK_LIGHTING, MARK_RGB, coverage_accuracy, marked_object,
                                       seen_whole)
from synthgen.render.renderer import prepare_asset, shared_renderer
from synthgen.render.scene_settle import drop_poses, rigid_body, settle
from synthgen.render.viewpoints import Viewpoint
from synthgen.scene import Appearance, Camera, Light, Lighting, ObjectPose, Scene
from library_objects import BOX_DIMS, CAN_DIMS, box_mesh, can_mesh, write_can_and_box

SMALL = dict(camera="custom", width=160, height=120, fx=150.0, distance="0.35:0.7", objects_per_image=(1, 4),
             split=(0.6, 0.2, 0.2), mode="scene")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    write_can_and_box(root / "meshes")
    demo_backgrounds(root / "backgrounds", n=3, size=(200, 150))
    return root


def _config(inputs, out, **changes) -> RenderConfig:
    fields = dict(SMALL, meshes=inputs / "meshes", backgrounds=inputs / "backgrounds", out=out, n=10, seed=5)
    fields.update(changes)
    return RenderConfig(**fields)


def _tree(out):
    files = {}
    for p in sorted(out.rglob("*")):
        if p.is_file() and p.name not in (writer.RUN_FILE, "dataset.json"):
            files[str(p.relative_to(out))] = p.read_bytes()
    return files


def _hull_depth(points: np.ndarray, hull: trimesh.Trimesh) -> np.ndarray:
    """How deep each point lies inside a convex hull (metres; negative outside: at most minus the distance)."""
    offsets = np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0])
    return np.min(offsets[None, :] - points @ hull.face_normals.T, axis=1)


def test_settled_objects_rest_on_the_table_or_on_each_other():
    can, box = rigid_body("can", can_mesh()), rigid_body("box", box_mesh())
    rests = {"can": stable_poses("cylinder", CAN_DIMS), "box": stable_poses("box", BOX_DIMS)}
    stacked = 0
    for seed in range(12):
        rng = np.random.default_rng([11, seed])
        bodies = [(can, box)[int(rng.integers(2))] for _ in range(5)]
        resting = [np.asarray(rests[b.name][int(rng.integers(len(rests[b.name])))]["T_rest_mesh"]) for b in bodies]
        poses = settle(bodies, drop_poses(bodies, resting, rng, spread_m=(0.02, 0.05)))
        hulls = [trimesh.convex.convex_hull(b.hull_vertices @ T[:3, :3].T + T[:3, 3]) for b, T in zip(bodies, poses)]
        surfaces = [trimesh.sample.sample_surface_even(h, 3000, seed=0)[0] for h in hulls]
        for k, (hull, pts) in enumerate(zip(hulls, surfaces)):
            lowest = hull.vertices[:, 2].min()
            assert lowest > -0.001, f"seed {seed}: body {k} sinks {-lowest * 1000:.1f} mm into the table"
            others = [j for j in range(len(hulls)) if j != k]
            for j in others:
                assert _hull_depth(pts, hulls[j]).max() < 0.002, f"seed {seed}: bodies {k} and {j} interpenetrate"
            if lowest > 0.002:  # not on the table: it must lean or lie on another body
                gap = min(-_hull_depth(pts, hulls[j]).max() for j in others)
                assert gap < 0.004, f"seed {seed}: body {k} floats {lowest * 1000:.0f} mm up, {gap * 1000:.1f} mm from all"
                stacked += 1
    assert stacked > 0, "tight drops of five objects should leave some on top of others"


MARKED = ("can_a", "box", "can_b")


def _marked_objects():
    """Two marked cylinders and a marked box (top faces red): render assets and primitives by name."""
    can_asset, can_primitive = marked_object("cylinder", {"radius": 0.03, "height": 0.09})
    box_asset, box_primitive = marked_object("box", {"extents": [0.1, 0.07, 0.05]})
    return ({"can_a": can_asset, "box": box_asset, "can_b": can_asset},
            {"can_a": can_primitive, "box": box_primitive, "can_b": can_primitive})


def test_scene_labels_match_the_rendered_faces_and_k_is_exact():
    """Settled marked objects under white ambient light: each fully seen top face's red coverage in the
    scene-mode render has its centroid and its moment-matched size within 0.5 px of its label."""
    assets, primitives = _marked_objects()
    bodies = [rigid_body(n, assets[n].mesh) for n in MARKED]
    camera = make_camera("custom", 320, 240, 300.0)
    checked = 0
    for seed in range(4):
        rng = np.random.default_rng([12, seed])
        poses = settle(bodies, drop_poses(bodies, [np.eye(4)] * 3, rng, spread_m=(0.06, 0.08), max_tilt=0.05))
        centre = np.mean([T[:3, 3] for T in poses], axis=0)
        viewpoint = Viewpoint(math.radians(rng.uniform(45, 85)), rng.uniform(0, 2 * math.pi), 0.6, rng.uniform(-3, 3))
        scene = Scene(camera.posed(viewpoint.T_world_cam(centre)),
                      tuple(ObjectPose(n, T) for n, T in zip(MARKED, poses)), MARK_LIGHTING)
        render = shared_renderer(SUPERSAMPLE).render(scene, assets)
        labels = scene_labels(scene, primitives, render.depth, render.masks, min_visible=0.99)
        rgb = render.rgba[..., :3].astype(np.float64)
        mark = rgb @ np.array(MARK_RGB, float) / 255.0
        body = rgb @ np.array(BODY_RGB, float) / 255.0
        for label in labels:
            k = MARKED.index(label.object)
            share = np.divide(mark, mark + body, out=np.zeros_like(mark), where=(mark + body) > 0)
            coverage = share * render.masks[k]
            if label.face != primitives[label.object].faces[0]["name"] or label.rbox[3] < 12 or \
                    not seen_whole(label.polygon_px, render.masks, k):
                continue  # only the marked face, whole in the image, not edge-on (a pixel is much of it)
            accuracy = coverage_accuracy(coverage, label.rbox, label.shape)
            assert accuracy.centre_error_px < 0.5, (seed, label.object, accuracy)
            assert abs(accuracy.major_error_px) < 0.5 and abs(accuracy.minor_error_px) < 0.5, (seed, accuracy)
            checked += 1
    assert checked >= 4


def test_an_object_hidden_behind_another_gets_its_true_lower_visibility():
    """A can behind a tall box, seen from low: its label's visibility is the share of its top's red
    pixels that remain when the box is drawn (counted in two independent renders)."""
    can_pose = np.eye(4)
    box_pose = np.eye(4)
    box_pose[:3, 3] = [0.0, -0.09, 0.0]
    tall_asset, tall_primitive = marked_object("box", {"extents": [0.2, 0.04, 0.14]})
    can_asset, can_primitive = marked_object("cylinder", {"radius": 0.04, "height": 0.1})
    camera = make_camera("custom", 320, 240, 300.0).posed(
        Viewpoint(math.radians(25), -math.pi / 2, 0.7).T_world_cam((0.0, 0.0, 0.1)))
    assets = {"can": can_asset, "tall": tall_asset}
    primitives = {"can": can_primitive, "tall": tall_primitive}
    renderer = shared_renderer(SUPERSAMPLE)
    alone = Scene(camera, (ObjectPose("can", can_pose),), MARK_LIGHTING)
    both = Scene(camera, (ObjectPose("can", can_pose), ObjectPose("tall", box_pose)), MARK_LIGHTING)

    def red_of_can(render):
        rgb = render.rgba[..., :3].astype(int)
        return (rgb[..., 0] > 200) & (rgb[..., 2] < 60) & render.masks[0]

    full = renderer.render(alone, assets)
    hidden = renderer.render(both, assets)
    truth = red_of_can(hidden).sum() / red_of_can(full).sum()
    assert 0.15 < truth < 0.85, f"the set-up must hide part of the can's top (seen: {truth:.2f})"
    label_alone = [lab for lab in scene_labels(alone, primitives, full.depth, full.masks, 0.01) if lab.face == "top"][0]
    label = [lab for lab in scene_labels(both, primitives, hidden.depth, hidden.masks, 0.01)
             if lab.object == "can" and lab.face == "top"][0]
    assert label_alone.visibility > 0.97
    assert abs(label.visibility - truth * label_alone.visibility) < 0.03, (label.visibility, truth)
    assert not [lab for lab in scene_labels(both, primitives, hidden.depth, hidden.masks, 0.9) if lab.object == "can"]


def test_shadows_darken_the_photo_under_objects_and_nowhere_far(tmp_path):
    """A grey photo, one box, one light from 45 deg: the table darkens where the box's shadow falls
    (the box's corners thrown along the light onto z = 0, then into the image) and stays the photo's
    grey far from it."""
    library = tmp_path / "meshes"
    write_can_and_box(library)
    shutil.rmtree(library / "can")
    photos = tmp_path / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "grey.png"), np.full((240, 320, 3), 150, np.uint8))
    config = RenderConfig(meshes=library, backgrounds=photos, out=tmp_path / "out", mode="scene", camera="custom",
                          width=320, height=240, fx=300.0, distance="0.6:0.6", elevation="80:90",
                          objects_per_image=(1, 1), augment=False, appearance="fixed", image_format="png",
                          split=(1, 0, 0), procedural_backgrounds=0.0)  # one photo: one split, no table tops
    maker = SceneImageMaker(config)
    light = Light((0.5, 0.5, -math.sqrt(0.5)), (1.0, 1.0, 1.0), 3.0)
    scene_mode.sample_lighting, original = (lambda rng: Lighting((light,), (0.3, 0.3, 0.3))), scene_mode.sample_lighting
    try:
        image, _, scene, _ = maker.compose(0)
    finally:
        scene_mode.sample_lighting = original
    camera, T = scene.camera, scene.objects[0].T_world_obj
    lo, hi = maker.asset("box").mesh.bounds
    top = np.array([[x, y, hi[2]] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) @ T[:3, :3].T + T[:3, 3]
    thrown = top - top[:, 2:3] / light.direction_world[2] * np.array(light.direction_world)
    footprint = np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) @ T[:3, :3].T + T[:3, 3]
    shadow = np.zeros(image.shape[:2], np.uint8)
    cv2.fillConvexPoly(shadow, cv2.convexHull(np.round(project_points(
        camera.K, camera.T_cam_world, np.vstack([thrown, footprint]))).astype(np.int32)), 1)
    box_pixels = maker.renderer.render(scene, {"box": maker.asset("box")}).masks[0]
    inner = cv2.erode(shadow, np.ones((7, 7), np.uint8)).astype(bool) & ~cv2.dilate(
        box_pixels.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    far = ~cv2.dilate(shadow | box_pixels.astype(np.uint8), np.ones((61, 61), np.uint8)).astype(bool)
    grey = image.astype(float).mean(axis=2)
    assert inner.sum() > 200 and far.sum() > 1000
    assert np.median(grey[inner]) < 0.8 * 150, "the shadow must darken the photo"
    assert np.abs(np.median(grey[far]) - 150) <= 1, "far from the box the photo is untouched"


def test_same_seed_same_bytes_for_1_and_2_workers_and_resume(inputs, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    writer.render(_config(inputs, one))
    writer.render(_config(inputs, two, workers=2))
    reference = _tree(one)
    assert sum(k.startswith("images/") for k in reference) == 10
    assert _tree(two) == reference
    for k in (2, 7):  # a run that stopped before these: their records and images are missing
        (two / "records" / f"{k:06d}.json").unlink()
    summary = writer.render(_config(inputs, two, workers=2))
    assert _tree(two) == reference
    assert summary["config"]["mode"] == "scene"
    doc = json.loads((one / "annotations" / "instances_train.json").read_text())
    assert doc["annotations"], "scene-mode images carry labels"
    used = {split: {im["background"] for im in json.loads((one / "annotations" / f"instances_{split}.json")
                                                          .read_text())["images"]} for split in ("train", "val", "test")}
    assert all(used.values()) and not (used["train"] & (used["val"] | used["test"]))  # each split its own photos
    assert validate(one).problems == []
    record = json.loads((one / "records" / "000000.json").read_text())
    K = np.array(record["scene"]["camera"]["K"])
    assert record["camera"] == {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    with pytest.raises(Exception, match="differs in mode"):
        writer.render(_config(inputs, one, mode="paste"))
    sheet = show(one, 4, tmp_path / "sheet.png")
    assert cv2.imread(str(sheet)) is not None


def test_a_photo_with_camera_and_depth_puts_the_objects_on_its_table(inputs, tmp_path):
    """A photo whose camera file gives K only, with depth of a tilted table plane: RANSAC finds the
    table, so every settled object's lowest point lies on the photo's own plane (in its camera frame),
    and the record's K is the photo's, scaled to the output size."""
    photos = tmp_path / "posed"
    photos.mkdir()
    K = np.array([[250.0, 0.0, 159.5], [0.0, 250.0, 119.5], [0.0, 0.0, 1.0]])
    T_world_cam = Viewpoint(math.radians(55), 0.4, 0.8).T_world_cam((0.0, 0.0, 0.0))
    u, v = np.meshgrid(np.arange(320.0), np.arange(240.0))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    down = rays @ T_world_cam[2, :3]
    depth = np.where(down < 0, -T_world_cam[2, 3] / np.minimum(down, -1e-9), 0.0)
    photo = photos / "table.png"
    cv2.imwrite(str(photo), np.full((240, 320, 3), 120, np.uint8))
    write_sidecars(photo, Camera(K, 320, 240, T_world_cam), depth, table_is_world=False)
    config = _config(inputs, tmp_path / "out", backgrounds=photos, width=160, height=120, fx=100.0, split=(1, 0, 0),
                     procedural_backgrounds=0.0)
    maker = SceneImageMaker(config)
    for index in range(3):
        _, _, scene, _ = maker.compose(index)
        np.testing.assert_allclose(scene.camera.K, [[125.0, 0.0, 79.5], [0.0, 125.0, 59.5], [0.0, 0.0, 1.0]])
        true_from_scene = T_world_cam @ scene.camera.T_cam_world  # the scene's world -> the photo's true world
        lows = []
        for obj in scene.objects:
            pts = maker.asset(obj.name).mesh.vertices @ obj.T_world_obj[:3, :3].T + obj.T_world_obj[:3, 3]
            true_z = pts @ true_from_scene[2, :3] + true_from_scene[2, 3]
            np.testing.assert_allclose(true_z, pts[:, 2], atol=0.003)  # the same table plane
            lows.append(pts[:, 2].min())
        assert min(lows) < 0.002, "objects stand on the photo's table"


def test_cli_renders_a_scene_dataset_that_validates_and_shows(inputs, tmp_path):
    out = tmp_path / "cli"
    args = ["render", "--meshes", str(inputs / "meshes"), "--backgrounds", str(inputs / "backgrounds"), "--out",
            str(out), "-n", "3", "--mode", "scene", "--camera", "custom", "--width", "160", "--height", "120",
            "--fx", "150", "--distance", "0.35:0.7"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert json.loads((out / "dataset.json").read_text())["config"]["mode"] == "scene"
    assert CliRunner().invoke(main, ["validate", str(out)]).exit_code == 0
    result = CliRunner().invoke(main, ["show", str(out), "--n", "3", "--out", str(tmp_path / "sheet.png")])
    assert result.exit_code == 0 and cv2.imread(str(tmp_path / "sheet.png")) is not None
    bad = CliRunner().invoke(main, [*args[:-2], "--mode", "3d"])
    assert bad.exit_code == 2 and "--mode" in bad.output


def test_capture_sim_views_give_camera_table_and_light(inputs, tmp_path):
    """capture-sim's views carry the cell camera, its table (z = 0) and its light: scene mode renders
    from that camera (K scaled to the output), stands the objects on z = 0 and lights them from there."""
    from grasp.backgrounds import capture_sim
    from grasp.cell import default_camera

    capture_sim(tmp_path / "sim", n=1, seed=2)
    record = json.loads((tmp_path / "sim" / "sim-cell-000.camera.json").read_text())
    config = _config(inputs, tmp_path / "out", backgrounds=tmp_path / "sim", split=(1, 0, 0))
    assert config.procedural_backgrounds == 0.0  # capture-sim's views are marked: no table tops by default
    maker = SceneImageMaker(config)
    _, _, scene, _ = maker.compose(0)
    cell = default_camera()
    np.testing.assert_allclose(scene.camera.T_world_cam, cell.T_world_cam)
    enlarged_width = round(cell.width * max(160 / cell.width, 120 / cell.height))  # fitted by height, cropped
    assert scene.camera.fx == pytest.approx(cell.fx * enlarged_width / cell.width)
    assert scene.camera.fy == pytest.approx(cell.fy * 120 / cell.height)
    assert scene.camera.cx == pytest.approx((cell.cx + 0.5) * enlarged_width / cell.width - 0.5
                                            - (enlarged_width - 160) // 2)
    toward = np.asarray(record["light_toward_world"]) / np.linalg.norm(record["light_toward_world"])
    np.testing.assert_allclose(scene.lighting.lights[0].direction_world, -toward, atol=1e-9)
    lows = [(maker.asset(o.name).mesh.vertices @ o.T_world_obj[:3, :3].T + o.T_world_obj[:3, 3])[:, 2].min()
            for o in scene.objects]
    assert min(lows) == pytest.approx(0.0, abs=0.002)


def test_extra_unlabelled_objects_settle_render_and_get_no_label(inputs, tmp_path):
    """The distractor hook: items without a primitive are dropped, settled and rendered with the rest,
    recorded unlabelled, and no label is made for them."""
    blob = trimesh.creation.icosphere(subdivisions=2, radius=0.04)
    blob.apply_translation([0.0, 0.0, 0.04])
    blob.visual.vertex_colors = [30, 200, 60, 255]
    extra = SceneItem(prepare_asset("distractor/blob", blob), None, Appearance(), 0.0, np.eye(4))

    class WithBlob(SceneImageMaker):
        def extra_items(self, rng):
            return [extra]

    maker = WithBlob(_config(inputs, tmp_path / "out", objects_per_image=(1, 1), augment=False, image_format="png",
                             elevation="60:90"))  # from above: the blob's lit top, not its shaded side, fills its mask
    image, labels, scene, _ = maker.compose(0)
    assert [o.labelled for o in scene.objects] == [True, False]
    assert {label.object for label in labels} <= {"can", "box"}
    blob_pose = scene.objects[1].T_world_obj
    assert (blob.vertices @ blob_pose[:3, :3].T + blob_pose[:3, 3])[:, 2].min() == pytest.approx(0.0, abs=0.002)
    render = maker.renderer.render(scene, {o.name: (extra.asset if not o.labelled else maker.asset(o.name))
                                           for o in scene.objects})
    seen = render.masks[1]
    assert seen.sum() > 50, "the blob is in view"
    green = image[seen].astype(int)
    assert np.median(green[:, 1] - np.maximum(green[:, 0], green[:, 2])) > 15, "its pixels are the blob's green"
