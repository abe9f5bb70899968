"""Renderer, cameras, lights and materials: pixels land where OpenCV's convention says they should."""

import io
import math

import numpy as np
import pytest
import trimesh
from PIL import Image

from synthgen.errors import UserError
from synthgen.geometry import project_points
from synthgen.render.appearance import (FIXED_APPEARANCE, procedural_colours, procedural_texture_seed, rotate_hue,
                                       sample_appearance, styled_mesh)
from synthgen.render.camera import CAMERA_PRESETS, make_camera
from synthgen.render.lighting import FIXED_LIGHTING, colour_temperature_rgb, sample_lighting
from synthgen.render.renderer import Renderer, RenderAsset, prepare_asset
from synthgen.render.viewpoints import Viewpoint
from synthgen.scene import Appearance, Lighting, ObjectPose, Scene

AMBIENT_WHITE = Lighting((), (1.0, 1.0, 1.0))


def _can(radius=0.04, height=0.1):
    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=96)
    mesh.apply_translation([0, 0, height / 2])
    return mesh


def _scene(camera, objects, lighting=FIXED_LIGHTING):
    return Scene(camera, tuple(objects), lighting)


def test_camera_presets_and_custom():
    d435 = make_camera("d435")
    assert (d435.width, d435.height, d435.fx) == (640, 480, 615.0)
    assert (d435.cx, d435.cy) == (319.5, 239.5)
    assert (make_camera("zed-vga").width, make_camera("zed-vga").height) == (672, 376)
    assert (make_camera("zed-hd720").width, make_camera("zed-hd720").height) == (1280, 720)
    default = make_camera()
    assert (default.width, default.height) == (640, 480)
    assert 50 < math.degrees(2 * math.atan(default.width / 2 / default.fx)) < 70  # a realistic field of view
    small = make_camera("d435", width=160)
    assert (small.width, small.height, small.fx) == (160, 120, 615.0 / 4)
    custom = make_camera("custom", width=100, height=50, fx=80.0)
    assert (custom.fy, custom.cx, custom.cy) == (80.0, 49.5, 24.5)
    for bad in (dict(preset="webcam"), dict(preset="custom", width=100), dict(preset="d435", width=100, height=100),
                dict(preset="custom", width=100, height=100, fx=-1.0)):
        with pytest.raises(UserError):
            make_camera(**bad)
    assert set(CAMERA_PRESETS) >= {"zed-vga", "zed-hd720", "d435", "default"}


def test_vertices_render_at_their_projected_pixels():
    """The half-pixel offset: a box seen from straight above covers exactly the pixel centres inside
    the projection of its top square, for principal points whose fractions would expose a 1/2 px drift."""
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    top = np.array([[x, y, 0.05] for x in (-0.05, 0.05) for y in (-0.05, 0.05)])  # 0.95 m from the camera
    renderer = Renderer(supersample=1)
    for cx, cy in ((97.3, 81.8), (97.8, 81.2), (98.05, 80.6)):
        camera = make_camera("custom", width=200, height=160, fx=400.0, cx=cx, cy=cy)
        camera = camera.posed(Viewpoint(math.radians(90), 0.0, 1.0).T_world_cam())
        scene = _scene(camera, [ObjectPose("b", np.eye(4))], AMBIENT_WHITE)
        frame = renderer.render(scene, {"b": RenderAsset("b", box)})
        uv = project_points(camera.K, camera.T_cam_world, top)
        lo, hi = np.ceil(uv.min(axis=0)).astype(int), np.floor(uv.max(axis=0)).astype(int)
        expected = np.zeros((160, 200), bool)
        expected[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1] = True
        np.testing.assert_array_equal(frame.masks[0], expected)


def test_window_and_supersampling_render_the_same_pixels():
    camera = make_camera("default", 320, 240)
    camera = camera.posed(Viewpoint(math.radians(50), 0.4, 0.5, 0.3).T_world_cam([0, 0, 0.05]))
    objects, assets = [ObjectPose("can", np.eye(4))], {"can": prepare_asset("can", _can())}
    fine = Renderer(supersample=3)
    full = fine.render(_scene(camera, objects), assets)
    window = fine.render(_scene(camera.window(100, 60, 120, 110), objects), assets)
    np.testing.assert_array_equal(window.rgba, full.rgba[60:170, 100:220])
    np.testing.assert_allclose(window.depth, full.depth[60:170, 100:220], atol=1e-4)
    coarse = Renderer(supersample=1).render(_scene(camera, objects), assets)
    # Depth and masks are the centre samples: identical to a render without supersampling.
    np.testing.assert_array_equal(full.masks, coarse.masks)
    np.testing.assert_allclose(full.depth, coarse.depth, atol=1e-4)
    alpha = full.rgba[..., 3]
    edge = (alpha > 0) & (alpha < 255)
    assert edge.sum() > 50  # anti-aliased edges carry partial coverage
    assert (coarse.rgba[..., 3] % 255 == 0).all()


def test_shading_at_pixel_centres_keeps_coverage_depth_and_masks():
    """The sprites' renderer shades each pixel once and supersamples only coverage: alpha, depth and
    masks are those of the fully supersampled render; colour differs only near edges, and an edge pixel
    whose centre misses the object still gets the object's colour."""
    camera = make_camera("default", 320, 240)
    camera = camera.posed(Viewpoint(math.radians(50), 0.4, 0.5, 0.3).T_world_cam([0, 0, 0.05]))
    objects = [ObjectPose("can", np.eye(4), Appearance(texture_seed=4))]  # a procedural texture: colour detail
    assets = {"can": prepare_asset("can", _can(), texture="missing")}
    full = Renderer(supersample=3).render(_scene(camera, objects), assets)
    centres = Renderer(supersample=3, supersample_shading=False).render(_scene(camera, objects), assets)
    np.testing.assert_array_equal(centres.rgba[..., 3], full.rgba[..., 3])
    np.testing.assert_array_equal(centres.masks, full.masks)
    np.testing.assert_allclose(centres.depth, full.depth, atol=1e-4)
    alpha = full.rgba[..., 3]
    difference = np.abs(centres.rgba[..., :3].astype(int) - full.rgba[..., :3]).max(axis=2)
    assert np.median(difference[alpha == 255]) <= 2 and difference[alpha == 255].mean() < 3
    rim = (alpha > 0) & ~full.masks[0]  # partly covered, centre outside the can
    assert rim.sum() > 50 and (centres.rgba[rim, :3].max(axis=1) > 0).all()
    assert np.abs(centres.rgba[rim, :3].astype(int) - full.rgba[rim, :3]).mean() < 16


def test_one_sample_a_pixel_gives_alpha_where_drawn_and_black_elsewhere():
    camera = make_camera("default", 160, 120).posed(Viewpoint(math.radians(35), 0.5, 0.5).T_world_cam([0, 0, 0.05]))
    assets = {"can": prepare_asset("can", _can(), texture="missing")}
    scene = _scene(camera, [ObjectPose("can", np.eye(4), Appearance(texture_seed=3, hue_shift=0.4))])
    one = Renderer(supersample=1).render(scene, assets)
    centres = Renderer(supersample=1, supersample_shading=False).render(scene, assets)  # the same single sample
    drawn = one.depth > 0
    assert 500 < drawn.sum() < drawn.size
    np.testing.assert_array_equal(one.rgba[..., 3], np.where(drawn, 255, 0))
    np.testing.assert_array_equal(one.rgba[drawn], centres.rgba[drawn])
    assert not one.rgba[~drawn].any()
    np.testing.assert_array_equal(one.masks[0], drawn)


def test_two_objects_get_separate_masks_and_the_nearer_wins():
    camera = make_camera("default", 160, 120).posed(Viewpoint(math.radians(10), 0.0, 0.6).T_world_cam([0, 0, 0.05]))
    near, far = np.eye(4), np.eye(4)
    near[:3, 3] = [0.15, 0.02, 0.0]  # toward the camera (at +x), slightly to the side
    objects = [ObjectPose("can", far), ObjectPose("can", near)]
    frame = Renderer(supersample=1).render(_scene(camera, objects), {"can": RenderAsset("can", _can())})
    assert frame.masks.shape == (2, 120, 160)
    assert not (frame.masks[0] & frame.masks[1]).any()
    np.testing.assert_array_equal(frame.masks.any(axis=0), frame.depth > 0)
    alone = Renderer(supersample=1).render(_scene(camera, objects[:1]), {"can": RenderAsset("can", _can())})
    hidden = alone.masks[0] & ~frame.masks[0]
    assert hidden.sum() > 20 and frame.masks[1][hidden].all()  # the far can is hidden exactly where the near one is
    assert (frame.depth[hidden] < alone.depth[hidden]).all()


def test_rendering_is_deterministic_and_appearance_jitter_changes_colour_only():
    camera = make_camera("default", 160, 120).posed(Viewpoint(math.radians(40), 1.0, 0.4).T_world_cam([0, 0, 0.05]))
    asset = prepare_asset("can", _can(), texture="missing")
    renderer = Renderer(supersample=3)
    plain = renderer.render(_scene(camera, [ObjectPose("can", np.eye(4))]), {"can": asset})
    again = Renderer(supersample=3).render(_scene(camera, [ObjectPose("can", np.eye(4))]), {"can": asset})
    np.testing.assert_array_equal(plain.rgba, again.rgba)
    jitter = sample_appearance(np.random.default_rng(3))
    styled = renderer.render(_scene(camera, [ObjectPose("can", np.eye(4), jitter)]), {"can": asset})
    np.testing.assert_array_equal(plain.masks, styled.masks)
    np.testing.assert_allclose(plain.depth, styled.depth, atol=1e-4)
    inside = plain.rgba[..., 3] == 255
    assert np.abs(plain.rgba[inside, :3].astype(int) - styled.rgba[inside, :3]).mean() > 10
    # The procedural texture is a pattern (many colours), seeded.
    assert len(np.unique(styled.rgba[inside, :3] // 16, axis=0)) > 20
    vertices = asset.mesh.vertices
    np.testing.assert_array_equal(procedural_colours(vertices, 5), procedural_colours(vertices, 5))
    assert not np.array_equal(procedural_colours(vertices, 5), procedural_colours(vertices, 6))


def test_a_texture_painted_on_kept_geometry_renders_exactly_as_one_built_afresh():
    # The renderer keeps an asset's subdivided geometry and paints each new texture seed on it; a coated
    # lid (its own primitive) and a box drawn with flat normals take the same path.
    camera = make_camera("default", 160, 120).posed(Viewpoint(math.radians(40), 1.0, 0.4).T_world_cam([0, 0, 0.05]))
    lid = [{"name": "top", "shape": "circle", "centre": [0, 0, 0.1], "normal": [0, 0, 1]}]
    box = trimesh.creation.box([0.08, 0.06, 0.05])
    box.apply_translation([0, 0, 0.025])
    box.visual = trimesh.visual.ColorVisuals(box, face_colors=[200, 60, 60, 255])
    for asset in (prepare_asset("can", _can(), "missing", lid), prepare_asset("can", box, "missing")):
        first, second = (Appearance(texture_seed=seed, face_gloss=0.8) for seed in (5, 6))
        kept = Renderer(supersample=3)
        kept.render(_scene(camera, [ObjectPose("can", np.eye(4), first)]), {"can": asset})
        painted = kept.render(_scene(camera, [ObjectPose("can", np.eye(4), second)]), {"can": asset})
        afresh = Renderer(supersample=3).render(_scene(camera, [ObjectPose("can", np.eye(4), second)]), {"can": asset})
        assert (painted.rgba[..., 3] == 255).sum() > 500
        np.testing.assert_array_equal(painted.rgba, afresh.rgba)


def test_hue_rotation_turns_the_rendered_colours_and_styling_adds_only_procedural_textures():
    red = np.array([[255, 0, 0, 128]], np.uint8)
    np.testing.assert_array_equal(rotate_hue(red, 2 * math.pi / 3)[0, :3] // 8, [0, 255 // 8, 0])
    assert rotate_hue(red, 1.0)[0, 3] == 128
    mesh = _can()
    assert styled_mesh(mesh, None) is mesh and styled_mesh(mesh, 5) is not mesh
    assert procedural_texture_seed(Appearance(texture_seed=5), "ok") is None
    assert procedural_texture_seed(Appearance(texture_seed=5), "missing") == 5
    assert procedural_texture_seed(Appearance(texture_seed=5, retextured=True), "ok") == 5
    # A red textured quad (glTF, as loaded from the library's mesh.glb) under white ambient light renders
    # green when its hue is turned by a third of a turn; the mesh itself keeps its texture.
    quad = trimesh.Trimesh(vertices=[[-.1, -.1, 0], [.1, -.1, 0], [.1, .1, 0], [-.1, .1, 0]],
                           faces=[[0, 1, 2], [0, 2, 3]], process=False)
    quad.visual = trimesh.visual.TextureVisuals(uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
                                                image=Image.fromarray(np.full((8, 8, 3), [255, 0, 0], np.uint8)))
    glb = trimesh.load(io.BytesIO(quad.export(file_type="glb")), file_type="glb", force="mesh", process=False)
    camera = make_camera("default", 80, 60).posed(Viewpoint(math.radians(90), 0.0, 0.5).T_world_cam())
    asset = RenderAsset("quad", glb, "ok")
    renderer = Renderer(supersample=1)
    frames = [renderer.render(_scene(camera, [ObjectPose("quad", np.eye(4), Appearance(hue_shift=h))], AMBIENT_WHITE),
                              {"quad": asset}).rgba[30, 40] for h in (0.0, 2 * math.pi / 3, 0.0)]
    (r0, g0, _, a0), (r1, g1, _, _) = (f.astype(int) for f in frames[:2])
    assert a0 == 255 and r0 > 100 and g0 < 20 and g1 > 100 and r1 < 20
    np.testing.assert_array_equal(frames[0], frames[2])
    # Retextured (texture randomisation), the red quad shows the procedural pattern, not its own red.
    retextured = renderer.render(_scene(camera, [ObjectPose("quad", np.eye(4), Appearance(texture_seed=5, retextured=True))],
                                        AMBIENT_WHITE), {"quad": asset}).rgba
    inside = retextured[..., 3] == 255
    assert inside.sum() > 500 and not (retextured[inside, :3] == frames[0][:3]).all(axis=1).all()
    assert len(np.unique(retextured[inside, :3] // 16, axis=0)) > 5
    np.testing.assert_array_equal(retextured[..., :3][inside],
                                  renderer.render(_scene(camera, [ObjectPose("quad", np.eye(4), Appearance(
                                      texture_seed=5, retextured=True))], AMBIENT_WHITE), {"quad": asset}).rgba[..., :3][inside])


def test_sampled_appearance_retextures_half_the_renders_only_when_asked():
    drawn = [sample_appearance(np.random.default_rng([3, i]), retextured=True).retextured for i in range(400)]
    assert 0.4 < np.mean(drawn) < 0.6
    assert not any(sample_appearance(np.random.default_rng([3, i])).retextured for i in range(50))


def test_lighting_sampling():
    warm, cold = colour_temperature_rgb(2700), colour_temperature_rgb(9000)
    assert warm[0] == 1.0 and warm[2] < 0.6 and cold[2] == 1.0 and cold[0] < 1.0
    np.testing.assert_allclose(colour_temperature_rgb(6600), (1, 1, 1), atol=0.02)
    a, b = sample_lighting(np.random.default_rng([7, 1])), sample_lighting(np.random.default_rng([7, 1]))
    assert a == b
    many = [sample_lighting(np.random.default_rng([7, i])) for i in range(60)]
    assert {len(m.lights) for m in many} == {1, 2, 3}
    directions = np.array([light.direction_world for m in many for light in m.lights])
    assert (directions[:, 2] < -math.sin(math.radians(25)) + 1e-9).all()  # all from above the table
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
