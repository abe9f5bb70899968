"""Compositing: labels follow the pasted pixels, depth order, visibility under occlusion and truncation.

Sprites here are constructed (an anti-aliased disc, an opaque square), not rendered, so each test knows
the exact geometry it pastes; the visibility reference is computed with shapely polygons, independently
of the compositor's per-pixel bookkeeping.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from shapely.geometry import Polygon, box

from synthgen.dataset.composite import BLEND_MODES, SpritePixels, composite, place, prepare
from synthgen.geometry import ellipse_to_conic, ellipse_to_polygon, rbox_to_polygon
from synthgen.render.labels import FaceLabel
from synthgen.render.sprites import Sprite

SS = 8  # supersampling of the constructed sprites' coverage


def _coverage(polygon_px: np.ndarray, h: int, w: int) -> np.ndarray:
    """Pixel coverage (0..1) of a polygon in an h x w image, by 8x8 supersampling."""
    fine = np.zeros((h * SS, w * SS), np.uint8)
    pts = np.round(((polygon_px + 0.5) * SS - 0.5) * 16).astype(np.int32)
    cv2.fillPoly(fine, [pts], 255, cv2.LINE_8, shift=4)
    return cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def disc_sprite(w=60, h=40, colour=(220, 40, 40), name="disc", distance=0.5) -> Sprite:
    """An opaque ellipse filling a w x h sprite, labelled as its 'top' face."""
    rbox = np.array([(w - 1) / 2, (h - 1) / 2, w - 4.0, h - 4.0, 0.0])
    outline = ellipse_to_polygon(rbox, 256)
    alpha = _coverage(outline, h, w)
    rgba = np.zeros((h, w, 4), np.uint8)
    rgba[..., :3] = colour
    rgba[..., 3] = np.round(alpha * 255)
    face = FaceLabel("top", "ellipse", rbox, ellipse_to_polygon(rbox, 64), ellipse_to_conic(rbox),
                     alpha >= 0.5, float(np.pi * rbox[2] * rbox[3] / 4))
    return Sprite(name, "cylinder", rgba, (alpha > 0).astype(np.float32), (face,), distance, np.eye(3), (0, 0))


def square_sprite(side=40, colour=(40, 40, 220), name="square", distance=0.4) -> Sprite:
    """An opaque axis-aligned square with hard edges, labelled as its '+z' face."""
    rgba = np.zeros((side, side, 4), np.uint8)
    rgba[..., :3] = colour
    rgba[..., 3] = 255
    rbox = np.array([(side - 1) / 2, (side - 1) / 2, side, side, 0.0])
    face = FaceLabel("+z", "rectangle", rbox, rbox_to_polygon(rbox), None, np.ones((side, side), bool),
                     float(side * side))
    return Sprite(name, "box", rgba, np.ones((side, side), np.float32), (face,), distance, np.eye(3), (0, 0))


def test_sprite_pixels_are_bgr_premultiplied_by_alpha_rounded_to_nearest():
    # Every colour level under every alpha: c * a / 255 rounded (half up), channels turned to BGR.
    level, alpha = np.meshgrid(np.arange(256), np.arange(256))
    rgba = np.stack([level, 255 - level, (level * 7) % 256, alpha], axis=-1).astype(np.uint8)
    sprite = Sprite("swatch", "box", rgba, np.ones((256, 256), np.float32), (), 0.5, np.eye(3), (0, 0))
    bgra = SpritePixels.of(sprite).bgra
    expected = np.floor(rgba[..., 2::-1].astype(np.float64) * alpha[..., None] / 255.0 + 0.5)
    np.testing.assert_array_equal(bgra[..., :3], expected)
    np.testing.assert_array_equal(bgra[..., 3], alpha)


def _grey(h=120, w=160):
    return np.full((h, w, 3), 100, np.uint8)


def _at(p, centre_px):
    """The origin that puts prepared sprite ``p``'s sprite-centre label at about ``centre_px``."""
    c = p.A_local_sprite[:, :2] @ p.sprite.faces[0].rbox[:2] + p.A_local_sprite[:, 2]
    return (int(round(centre_px[0] - c[0])), int(round(centre_px[1] - c[1])))


@pytest.mark.parametrize("scale", [0.55, 1.0, 1.7])
def test_label_follows_pasted_pixels(scale):
    rng = np.random.default_rng(3)
    sprite = disc_sprite()
    p = prepare(SpritePixels.of(sprite), scale, 0.5, rng)
    image, labels = composite(_grey(), [(p, _at(p, (71.3, 58.8)))], ["none"], 0.5, rng)
    (label,) = labels
    # Segment the pasted disc by colour and fit its moments: centre and axes must match the label.
    mask = (np.abs(image.astype(int) - [40, 40, 220]).sum(axis=2) < 60).astype(np.uint8)
    m = cv2.moments(mask, binaryImage=True)
    centre = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    assert np.abs(centre - label.rbox[:2]).max() < 0.15
    axes = 4 * np.sqrt(np.array([m["mu20"], m["mu02"]]) / m["m00"])  # full axes of a filled ellipse
    np.testing.assert_allclose(axes, label.rbox[2:4], atol=0.6)
    np.testing.assert_allclose(label.rbox[2:4], sprite.faces[0].rbox[2:4] * scale, rtol=1e-9)
    assert label.visibility == pytest.approx(1.0, abs=0.03)


def test_paste_order_is_depth_order():
    rng = np.random.default_rng(0)
    far = prepare(SpritePixels.of(disc_sprite(colour=(250, 0, 0), distance=0.9)), 1.0, 0.9, rng)
    near = prepare(SpritePixels.of(square_sprite(colour=(0, 0, 250), distance=0.4)), 1.0, 0.4, rng)
    for placed in ([(far, _at(far, (80, 60))), (near, _at(near, (80, 60)))],
                   [(near, _at(near, (80, 60))), (far, _at(far, (80, 60)))]):
        image, labels = composite(_grey(), placed, ["none", "none"], 0.05, rng)
        assert tuple(image[60, 80]) == (250, 0, 0)  # the near square (RGB (0, 0, 250)) wins, in BGR
        names = {label.object: label for label in labels}
        assert names["disc"].visibility < 0.5 and names["square"].visibility == pytest.approx(1.0, abs=0.03)


def test_visibility_under_constructed_occlusion_and_border():
    rng = np.random.default_rng(7)
    disc = prepare(SpritePixels.of(disc_sprite(w=70, h=50)), 1.0, 0.9, rng)
    square = prepare(SpritePixels.of(square_sprite(side=40)), 1.0, 0.4, rng)
    width, height = 160, 120
    placed = [(disc, _at(disc, (12.0, 60.0))), (square, _at(square, (40.0, 80.0)))]  # cut by the left border
    _, labels = composite(_grey(height, width), placed, ["none", "none"], 0.01, rng)
    by_name = {label.object: label for label in labels}

    def image_polygon(p, origin):
        A = p.A_local_sprite + np.array([[0, 0, origin[0]], [0, 0, origin[1]]])
        return Polygon(p.sprite.faces[0].polygon_px @ A[:, :2].T + A[:, 2])

    face = image_polygon(disc, placed[0][1])
    occluder = Polygon(image_polygon(square, placed[1][1]).exterior)
    frame = box(-0.5, -0.5, width - 0.5, height - 0.5)
    expected = face.intersection(frame).difference(occluder).area / face.area
    assert 0.25 < expected < 0.6  # the set-up really occludes and truncates
    assert by_name["disc"].visibility == pytest.approx(expected, abs=0.03)
    assert by_name["square"].visibility == pytest.approx(1.0, abs=0.03)
    # with a higher threshold the disc's face is no longer labelled
    _, labels = composite(_grey(height, width), placed, ["none", "none"], 0.6, rng)
    assert [label.object for label in labels] == ["square"]


def test_an_unlabelled_distractor_hides_what_it_covers_and_adds_no_label():
    rng = np.random.default_rng(11)
    disc = prepare(SpritePixels.of(disc_sprite(w=70, h=50)), 1.0, 0.9, rng, "disc-key")
    square = square_sprite(side=36)
    distractor = Sprite("clutter", "distractor", square.rgba, square.depth, (), 0.4, np.eye(3), (0, 0))
    clutter = prepare(SpritePixels.of(distractor), 1.0, 0.4, rng, "clutter-key")
    disc_at, clutter_at = _at(disc, (80.0, 60.0)), (72, 48)
    _, labels = composite(_grey(), [(disc, disc_at), (clutter, clutter_at)], ["none", "none"], 0.01, rng)
    (label,) = labels
    A = disc.A_local_sprite + np.array([[0, 0, disc_at[0]], [0, 0, disc_at[1]]])
    face = Polygon(disc.sprite.faces[0].polygon_px @ A[:, :2].T + A[:, 2])
    edge = np.array([[-0.5, -0.5], [35.5, -0.5], [35.5, 35.5], [-0.5, 35.5]]) + clutter.A_local_sprite[:, 2] + clutter_at
    expected = face.difference(Polygon(edge)).area / face.area
    assert 0.5 < expected < 0.9  # the distractor really covers part of the face
    assert label.object == "disc" and label.sprite == "disc-key"
    assert label.visibility == pytest.approx(expected, abs=0.03)


@pytest.mark.parametrize("blend", BLEND_MODES)
def test_blends_change_only_the_sprite_window(blend):
    rng = np.random.default_rng(11)
    p = prepare(SpritePixels.of(disc_sprite()), 1.2, 0.5, rng)
    background = np.random.default_rng(1).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    origin = _at(p, (150.0, 60.0))  # partly outside the right border
    image, labels = composite(background, [(p, origin)], [blend], 0.3, rng)
    h, w = p.silhouette.shape
    outside = np.ones((120, 160), bool)
    outside[max(origin[1], 0):origin[1] + h, max(origin[0], 0):origin[0] + w] = False
    assert np.array_equal(image[outside], background[outside])
    # The object keeps its own colour away from its edge in every mode (Poisson cloning alone would
    # take the background's low frequencies and could wash a plain object out).
    interior = cv2.erode(p.silhouette.astype(np.uint8), np.ones((9, 9), np.uint8))[:, : 160 - origin[0]] > 0
    window = image[origin[1]:origin[1] + h, origin[0]:160]
    assert np.abs(window[interior].astype(int) - (40, 40, 220)).mean() < 8
    if blend == "none":  # hard edges: every pixel is the background's or (to 8-bit rounding) the sprite's colour
        changed = np.any(image != background, axis=2)
        assert np.abs(image[changed].astype(int) - (40, 40, 220)).max() <= 3
    assert len(labels) == 1 and 0.3 < labels[0].visibility < 0.75


def test_poisson_pastes_a_sprite_too_thin_for_its_grid():
    """A cable 3 px thick and 240 px long vanishes on the Poisson grid: it is pasted as it is."""
    rgba = np.zeros((5, 240, 4), np.uint8)
    rgba[1:4, :, :3], rgba[1:4, :, 3] = (250, 250, 0), 255
    thin = Sprite("cable", "distractor", rgba, np.ones((5, 240), np.float32), (), 0.5, np.eye(3), (0, 0))
    rng = np.random.default_rng(2)
    p = prepare(SpritePixels.of(thin), 1.0, 0.5, rng)
    image, _ = composite(_grey(120, 320), [(p, (30, 50))], ["poisson"], 0.5, rng)
    assert (image[..., 0] < 30).sum() > 400  # the yellow line (BGR blue 0) is there, two rows of it at least


def test_place_respects_max_overlap():
    rng = np.random.default_rng(5)
    prepared = [prepare(SpritePixels.of(disc_sprite()), 1.0, 0.5 + 0.01 * k, rng) for k in range(6)]
    placed = place(prepared, (320, 240), 0.0, rng)
    assert len(placed) >= 3
    canvas = np.zeros((240 + 200, 320 + 200), np.int32)
    for p, (x, y) in placed:
        h, w = p.silhouette.shape
        canvas[y + 100:y + 100 + h, x + 100:x + 100 + w] += p.silhouette
    assert canvas.max() == 1
