"""Labels agree with the pixels: a top face with a unique colour, segmented in the render, matches its
projected label to a small fraction of a pixel; faces that are hidden or point away are not labelled."""

import math

import numpy as np
import pytest
import trimesh

from synthgen.geometry import project_points
from synthgen.meshes.primitive import Primitive, labelled_faces
from synthgen.render.camera import make_camera
from synthgen.render.exactness import (BODY_RGB, MARK_LIGHTING, MARK_RGB, marked_coverage, marked_object,
                                       measure_label_accuracy)
from synthgen.render.labels import label_faces
from synthgen.render.renderer import Renderer, RenderAsset
from synthgen.render.sprites import render_sprite, resting_pose
from synthgen.render.viewpoints import ViewSpec, Viewpoint
from synthgen.scene import Appearance, ObjectPose, Scene

CAMERA = make_camera("default", 320, 240)
SPEC = ViewSpec.parse("20:90", "0.3:0.7")
CAN = {"radius": 0.04, "height": 0.1}
BOX = {"extents": [0.12, 0.08, 0.05]}


def _summary(results):
    a = np.array([[r.centre_error_px, r.major_error_px, r.minor_error_px, r.iou, r.minor_px] for r in results])
    return {"centre_max": a[:, 0].max(), "axis_max": np.abs(a[:, 1:3]).max(), "iou_min": a[:, 3].min(),
            "iou_median": np.median(a[:, 3]), "minor_px": (a[:, 4].min(), a[:, 4].max())}


@pytest.mark.parametrize("kind, dims", [("cylinder", CAN), ("box", BOX)])
def test_top_face_label_matches_its_segmentation(kind, dims):
    # Measured (30 views, 320x240, 3x3 supersampling): centre <= 0.05 px, size <= 0.08 px, IoU >= 0.996.
    results = measure_label_accuracy(kind, dims, CAMERA, SPEC, 30, np.random.default_rng([11, len(kind)]))
    assert len(results) == 30  # from 20 deg up the camera is always above the top face
    s = _summary(results)
    assert s["minor_px"][0] < 15 and s["minor_px"][1] > 40  # small and large, oblique and frontal faces
    assert s["centre_max"] < 0.15
    assert s["axis_max"] < 0.3
    assert s["iou_min"] > 0.99 and s["iou_median"] > 0.998


def test_ellipse_centre_is_not_the_projected_circle_centre():
    asset, primitive = marked_object("cylinder", CAN)
    view = Viewpoint(math.radians(25), 0.3, 0.22, 0.0)  # close and oblique: strong perspective
    sprite = render_sprite(asset, primitive, CAMERA, view, MARK_LIGHTING, Appearance())
    label = next(f for f in sprite.faces if f.name == "top")
    camera = CAMERA.posed(view.T_world_cam([0, 0, CAN["height"] / 2]))
    circle_centre_px = project_points(camera.K, camera.T_cam_world, [[0, 0, CAN["height"]]])[0] - sprite.crop_origin_px
    coverage = marked_coverage(sprite)
    v, u = np.mgrid[0:coverage.shape[0], 0:coverage.shape[1]]
    centroid = np.array([(coverage * u).sum(), (coverage * v).sum()]) / coverage.sum()
    assert np.linalg.norm(centroid - label.rbox[:2]) < 0.15
    assert np.linalg.norm(circle_centre_px - label.rbox[:2]) > 1.0
    assert np.linalg.norm(centroid - circle_centre_px) > 1.0


def test_top_seen_from_below_its_rim_plane_is_not_labelled():
    asset, primitive = marked_object("cylinder", CAN)
    # Target at mid-height 0.05 m; at 10 deg and 0.25 m the camera is 0.093 m high: under the 0.1 m rim.
    low = render_sprite(asset, primitive, CAMERA, Viewpoint(math.radians(10), 0.0, 0.25), MARK_LIGHTING, Appearance())
    assert low.faces == ()
    high = render_sprite(asset, primitive, CAMERA, Viewpoint(math.radians(20), 0.0, 0.25), MARK_LIGHTING, Appearance())
    assert [f.name for f in high.faces] == ["top"]  # 0.136 m high: the top, and never the bottom


def test_a_box_resting_on_its_side_labels_the_face_now_on_top():
    asset, primitive = marked_object("box", BOX)
    R = trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0])  # mesh +x points down
    R[2, 3] = BOX["extents"][0] / 2  # resting on the table
    primitive.stable_poses.append({"T_rest_mesh": R.tolist(), "probability": 0.5})
    sprite = render_sprite(asset, primitive, CAMERA, Viewpoint(math.radians(60), 0.5, 0.5), MARK_LIGHTING,
                           Appearance(), stable_pose=1)
    assert [f.name for f in sprite.faces] == ["-x"]
    label = sprite.faces[0]
    assert (resting_pose(primitive, 1)[:3, :3] @ [-1, 0, 0])[2] == pytest.approx(1.0)
    # The labelled face is the body-coloured one now on top; the marked +z face is on the side.
    assert label.visible_fraction == pytest.approx(1.0, abs=0.03)
    assert marked_coverage(sprite)[label.visible].mean() < 0.01


def test_a_bar_across_the_top_hides_exactly_the_pixels_it_covers():
    asset, primitive = marked_object("cylinder", CAN)
    bar = trimesh.creation.box((0.1, 0.02, 0.01))
    bar.apply_translation([0, 0, CAN["height"] + 0.005])  # lying on the lid, across it
    bar.visual = trimesh.visual.ColorVisuals(bar, face_colors=np.tile([*BODY_RGB, 255], (len(bar.faces), 1)))
    mesh = trimesh.util.concatenate([asset.mesh, bar])
    asset = RenderAsset("can_with_bar", mesh, "none")
    for view in (Viewpoint(math.radians(90), 0.0, 0.4), Viewpoint(math.radians(50), 1.0, 0.35, 0.3)):
        sprite = render_sprite(asset, primitive, CAMERA, view, MARK_LIGHTING, Appearance())
        label = next(f for f in sprite.faces if f.name == "top")
        seen = marked_coverage(sprite) > 0.5  # the lid's pixels that show its own colour
        iou = (seen & label.visible).sum() / (seen | label.visible).sum()
        assert iou > 0.98  # measured 1.0 from above, 0.988 oblique (the bar's side within 0.5 mm of the lid)
        assert 0.55 < label.visible_fraction < 0.8  # a 2 cm bar over an 8 cm lid hides about a third


def test_an_open_cup_is_not_hidden_by_its_own_interior():
    r, h = 0.04, 0.09
    wall = trimesh.creation.annulus(r_min=0.036, r_max=r, height=h, sections=128)
    wall.apply_translation([0, 0, h / 2])
    floor = trimesh.creation.cylinder(radius=0.036, height=0.004, sections=128)
    floor.apply_translation([0, 0, 0.002])
    cup = trimesh.util.concatenate([wall, floor])
    dims = {"radius": r, "height": h}
    primitive = Primitive("cup", "cylinder", dims, labelled_faces("cylinder", dims),
                          [{"T_rest_mesh": np.eye(4).tolist(), "probability": 1.0}], 0.3, 0.95)
    sprite = render_sprite(RenderAsset("cup", cup), primitive, CAMERA, Viewpoint(math.radians(55), 0.2, 0.35),
                           MARK_LIGHTING, Appearance())
    label = next(f for f in sprite.faces if f.name == "top")
    # Inside the rim the camera sees the interior wall and floor, behind the rim's plane: not occluders.
    assert label.visible_fraction == pytest.approx(1.0, abs=0.03)
    assert sprite.depth[label.visible].max() > sprite.depth[label.visible].min() + 0.03


def test_sphere_outline_matches_its_silhouette_off_axis():
    """A whole scene (not a sprite): the camera looks past the ball, whose outline is then an ellipse."""
    radius = 0.035
    ball = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    ball.apply_translation([0, 0, radius])
    dims = {"radius": radius}
    primitive = Primitive("ball", "sphere", dims, labelled_faces("sphere", dims),
                          [{"T_rest_mesh": np.eye(4).tolist(), "probability": 1.0}], 0.0, 1.0)
    T_world_ball = np.eye(4)
    T_world_ball[:3, 3] = [0.0, 0.12, 0.0]
    camera = CAMERA.posed(Viewpoint(math.radians(40), 0.0, 0.3, 0.0).T_world_cam([0, 0, radius]))
    scene = Scene(camera, (ObjectPose("ball", T_world_ball),), MARK_LIGHTING)
    frame = Renderer(supersample=3).render(scene, {"ball": RenderAsset("ball", ball)})
    (label,) = label_faces(primitive, T_world_ball, camera, frame.depth)
    assert label.shape == "ellipse" and label.rbox[2] > label.rbox[3] * 1.01  # off-axis: an ellipse
    alpha = frame.rgba[..., 3] / 255.0
    v, u = np.mgrid[0:alpha.shape[0], 0:alpha.shape[1]]
    centroid = np.array([(alpha * u).sum(), (alpha * v).sum()]) / alpha.sum()
    assert np.linalg.norm(centroid - label.rbox[:2]) < 0.15
    assert abs(alpha.sum() - label.area_px) / label.area_px < 0.01
    silhouette = alpha > 0.5
    assert (silhouette & label.visible).sum() / (silhouette | label.visible).sum() > 0.99


def test_marked_colours_are_distinct_channels():
    assert np.dot(MARK_RGB, BODY_RGB) == 0
