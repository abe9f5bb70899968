"""Sprites and their cache: cut exactly from the full frame, labels moved with the crop, cached
renders identical to fresh ones, keys that change with everything that changes the pixels."""

import json
import math

import cv2
import numpy as np
import pytest

from library_objects import box_mesh, can_mesh, write_object
from synthgen.errors import UserError
from synthgen.geometry import conic_to_ellipse
from synthgen.meshes import load_library
from synthgen.meshes.primitive import Primitive, labelled_faces
from synthgen.render.appearance import FIXED_APPEARANCE, sample_appearance
from synthgen.render.camera import make_camera
from synthgen.render.labels import label_faces
from synthgen.render.lighting import FIXED_LIGHTING, sample_lighting
from synthgen.render.preview import draw_sprite, draw_sprites
from synthgen.render.renderer import Renderer, load_asset, shared_renderer
from synthgen.render.sprites import sprite_renderer, SpriteCache, render_sprite, resting_pose, sample_stable_pose
from synthgen.render.viewpoints import Viewpoint
from synthgen.scene import ObjectPose, Scene

CAMERA = make_camera("default", 320, 240)
VIEW = Viewpoint(math.radians(55), 0.7, 0.45, 0.4)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    root = tmp_path_factory.mktemp("library")
    upright = [{"T_rest_mesh": np.eye(4).tolist(), "probability": 1.0}]
    write_object(root, "can", "cylinder", {"radius": 0.035, "height": 0.11},
                 can_mesh({"radius": 0.035, "height": 0.11}, sections=96), texture="missing", poses=upright)
    write_object(root, "box", "box", {"extents": [0.1, 0.06, 0.04]}, box_mesh({"extents": [0.1, 0.06, 0.04]}),
                 texture="missing", poses=upright)
    return root


def _assert_same_sprite(a, b):
    for field in ("rgba", "depth", "K"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert (a.object, a.kind, a.distance_m, tuple(a.crop_origin_px)) == (b.object, b.kind, b.distance_m,
                                                                        tuple(b.crop_origin_px))
    assert len(a.faces) == len(b.faces)
    for f, g in zip(a.faces, b.faces):
        assert (f.name, f.shape, f.area_px) == (g.name, g.shape, g.area_px)
        np.testing.assert_array_equal(f.rbox, g.rbox)
        np.testing.assert_array_equal(f.polygon_px, g.polygon_px)
        np.testing.assert_array_equal(f.visible, g.visible)
        assert (f.conic is None) == (g.conic is None)
        if f.conic is not None:
            np.testing.assert_array_equal(f.conic, g.conic)


def test_cache_hit_returns_the_arrays_of_a_fresh_render(library, tmp_path):
    appearance, lighting = sample_appearance(np.random.default_rng(1)), sample_lighting(np.random.default_rng(2))
    cache = SpriteCache(tmp_path / "cache", library, CAMERA)
    first = cache.get("can", VIEW, lighting, appearance)
    assert (cache.hits, cache.misses) == (0, 1)
    assert cache.get("can", VIEW, lighting, appearance) is first  # from memory
    stored = sorted((tmp_path / "cache" / "can").glob("*.sprite"))
    assert len(stored) == 1 and not list((tmp_path / "cache" / "can").glob(".*"))  # no temporary left
    reread = SpriteCache(tmp_path / "cache", library, CAMERA).get("can", VIEW, lighting, appearance)
    _assert_same_sprite(first, reread)
    assert not reread.rgba.flags.writeable  # shared arrays are read-only
    entry = cache.entries["can"]
    fresh = render_sprite(load_asset(entry), entry.primitive, CAMERA, VIEW, lighting, appearance, 0, sprite_renderer())
    _assert_same_sprite(first, fresh)


def test_a_render_does_not_depend_on_what_the_process_drew_before(library):
    """A sprite is byte-identical whether its renderer is fresh or first drew a frame far larger than
    any earlier one (the buffer once grew with such frames, and llvmpipe's precision with it)."""
    entry = {e.name: e for e in load_library(library)}
    can, box = load_asset(entry["can"]), load_asset(entry["box"])
    fresh = render_sprite(can, entry["can"].primitive, CAMERA, VIEW, FIXED_LIGHTING, FIXED_APPEARANCE,
                          renderer=Renderer(3))
    seasoned = Renderer(3)
    close_up = Viewpoint(math.radians(85), 0.0, 0.12, 0.0)  # a box filling a 1280x720 frame, 3x finer
    render_sprite(box, entry["box"].primitive, make_camera("zed-hd720"), close_up, FIXED_LIGHTING,
                  FIXED_APPEARANCE, renderer=seasoned)
    again = render_sprite(can, entry["can"].primitive, CAMERA, VIEW, FIXED_LIGHTING, FIXED_APPEARANCE,
                          renderer=seasoned)
    _assert_same_sprite(fresh, again)


def test_keys_follow_everything_that_changes_the_pixels(library, tmp_path):
    cache = SpriteCache(tmp_path, library, CAMERA)
    base = cache.key("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    assert base == SpriteCache(tmp_path, library, CAMERA).key("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    others = {
        cache.key("can", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE),
        cache.key("box", Viewpoint(VIEW.elevation, VIEW.azimuth, VIEW.distance + 1e-6, VIEW.roll),
                  FIXED_LIGHTING, FIXED_APPEARANCE),
        cache.key("box", VIEW, sample_lighting(np.random.default_rng(0)), FIXED_APPEARANCE),
        cache.key("box", VIEW, FIXED_LIGHTING, sample_appearance(np.random.default_rng(0))),
        SpriteCache(tmp_path, library, make_camera("d435", 320, 240)).key("box", VIEW, FIXED_LIGHTING,
                                                                          FIXED_APPEARANCE),
        SpriteCache(tmp_path, library, CAMERA, supersample=1).key("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE),
    }
    assert base not in others and len(others) == 6
    with pytest.raises(UserError, match="not in the mesh library"):
        cache.get("mug", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    with pytest.raises(UserError, match="stable pose"):
        cache.get("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE, stable_pose=3)


def test_editing_the_library_or_corrupting_an_entry_renders_again(library, tmp_path):
    cache = SpriteCache(tmp_path, library, CAMERA)
    sprite = cache.get("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    path = cache.path("box", cache.key("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE))
    whole = path.read_bytes()
    for damaged in (whole[:100], whole[:len(whole) - 64]):  # cut in the header, cut in the compressed body
        path.write_bytes(damaged)
        again = SpriteCache(tmp_path, library, CAMERA)
        _assert_same_sprite(again.get("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE), sprite)
        assert again.misses == 1 and path.read_bytes() == whole
    record_path = library / "box" / "primitive.json"
    original = record_path.read_text()
    try:
        record = json.loads(original)
        record["residual_mm"] = 0.3
        record_path.write_text(json.dumps(record))
        edited = SpriteCache(tmp_path, library, CAMERA).key("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    finally:
        record_path.write_text(original)
    assert edited != cache.key("box", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)


def test_sprite_is_the_full_frame_cut_at_its_origin_with_labels_moved(library, tmp_path):
    cache = SpriteCache(tmp_path, library, CAMERA)
    entry = cache.entries["box"]
    asset = load_asset(entry)
    sprite = render_sprite(asset, entry.primitive, CAMERA, VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    T_world_obj = resting_pose(entry.primitive)
    frame_camera = CAMERA.posed(VIEW.T_world_cam([0, 0, 0.02]))
    frame = shared_renderer().render(Scene(frame_camera, (ObjectPose("box", T_world_obj),), FIXED_LIGHTING),
                                     {"box": asset})
    x0, y0 = sprite.crop_origin_px
    h, w = sprite.rgba.shape[:2]
    np.testing.assert_array_equal(sprite.rgba, frame.rgba[y0:y0 + h, x0:x0 + w])
    assert frame.rgba[..., 3].sum() == sprite.rgba[..., 3].astype(np.int64).sum()  # nothing cut off
    alpha = sprite.rgba[..., 3]
    assert alpha[0].max() == alpha[-1].max() == alpha[:, 0].max() == alpha[:, -1].max() == 0  # 1 px margin
    assert alpha[1].max() > 0 and alpha[-2].max() > 0 and alpha[:, 1].max() > 0 and alpha[:, -2].max() > 0
    (full_label,) = label_faces(entry.primitive, T_world_obj, frame_camera, frame.depth)
    (label,) = sprite.faces
    np.testing.assert_allclose(label.rbox, full_label.rbox - [x0, y0, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(label.polygon_px, full_label.polygon_px - [x0, y0], atol=1e-9)
    np.testing.assert_array_equal(label.visible, full_label.visible[y0:y0 + h, x0:x0 + w])
    assert full_label.visible.sum() == label.visible.sum()


def test_ellipse_labels_carry_a_consistent_conic(library, tmp_path):
    sprite = SpriteCache(tmp_path, library, CAMERA).get("can", VIEW, FIXED_LIGHTING, FIXED_APPEARANCE)
    (label,) = sprite.faces
    assert label.shape == "ellipse" and label.polygon_px.shape == (64, 2)
    np.testing.assert_allclose(conic_to_ellipse(label.conic), label.rbox, atol=1e-6)
    h, w = sprite.rgba.shape[:2]
    assert (label.polygon_px >= -0.5).all() and (label.polygon_px[:, 0] <= w - 0.5).all()
    assert 0.97 < label.visible_fraction < 1.03


def test_draw_sprite_pictures(library, tmp_path):
    cache = SpriteCache(tmp_path / "cache", library, CAMERA)
    sprites = [cache.get(name, VIEW, FIXED_LIGHTING, sample_appearance(np.random.default_rng(k)))
               for k, name in enumerate(["can", "box", "can"])]
    one = cv2.imread(str(draw_sprite(sprites[1], tmp_path / "box.png")))
    assert one is not None and min(one.shape[:2]) >= 1 and max(one.shape[:2]) >= 256
    assert (np.abs(one.astype(int) - [0, 255, 255]).sum(axis=-1) < 60).sum() > 100  # yellow rectangle drawn
    sheet = cv2.imread(str(draw_sprites(sprites, tmp_path / "sheet.png", columns=2, cell=128)))
    assert sheet.shape == (256, 256, 3)


def test_stable_poses_are_drawn_by_their_probabilities():
    dims = {"extents": [0.1, 0.06, 0.04]}
    poses = [{"T_rest_mesh": np.eye(4).tolist(), "probability": p} for p in (0.7, 0.2, 0.1, 0.0)]
    primitive = Primitive("box", "box", dims, labelled_faces("box", dims), poses, 0.0, 1.0)
    draws = [sample_stable_pose(primitive, np.random.default_rng([3, i])) for i in range(2000)]
    counts = np.bincount(draws, minlength=4) / len(draws)
    np.testing.assert_allclose(counts, [0.7, 0.2, 0.1, 0.0], atol=0.03)
    assert sample_stable_pose(primitive, np.random.default_rng(8)) == sample_stable_pose(primitive, np.random.default_rng(8))
