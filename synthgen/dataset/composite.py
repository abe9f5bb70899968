"""Compositing: paste rendered sprites onto a background with occlusion, blend them, carry their labels.

Placement follows "Cut, Paste and Learn" (Dwibedi et al., ICCV 2017): objects land at random positions,
overlapping up to a limit, and each is blended by a mode drawn per object (none, feather, Poisson,
motion blur), so a detector cannot key on pasting artefacts. Two things keep the labels exact:

* a sprite moves into the image by one similarity ``A_img_sprite`` (scale = rendered distance /
  placed distance, a sub-pixel translation), and every label moves with that same map
  (:func:`synthgen.geometry.transform_rbox`, polygons by ``A``);
* objects are pasted far to near and each pixel remembers which object was pasted last, so a
  face's *visibility* -- the fraction of its projected area seen in the final image -- counts self-
  occlusion in the sprite, occlusion by every later (nearer) object and truncation by the image border.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from synthgen.geometry import affine_points, affine_similarity, transform_rbox
from synthgen.memory import array_bytes
from synthgen.render.sprites import Sprite, sprite_bytes

BLEND_MODES = ("none", "feather", "poisson", "motion")
MARGIN_PX = 8  # room around a prepared sprite for feathering and motion blur
POISSON_GRID_PX = 32  # the Poisson membrane is solved on a grid at most this many pixels across


@dataclass(frozen=True, eq=False)
class Label:
    """One labelled face in image pixels (full outline, even where occluded or outside the image)."""

    object: str
    face: str
    shape: str                 # "ellipse" | "rectangle"
    rbox: np.ndarray           # (5,) [cx, cy, w, h, angle_deg]
    polygon_px: np.ndarray     # (N, 2) exact outline
    visibility: float          # fraction of the face's projected area seen in the final image
    sprite: str = ""           # the cache key of the sprite it was pasted from ("" when not pasted)


@dataclass(frozen=True, eq=False)
class SpritePixels:
    """A sprite in the form the compositor warps, computed once per sprite: premultiplied BGRA (so that
    interpolated edges carry no dark fringe) and its faces' visible masks, both uint8. ``sprite`` keeps
    the record without its pixel arrays (rgba, depth and masks live on only as these), so a cache of
    sprites ready to paste holds each one's pixels once."""

    sprite: Sprite
    bgra: np.ndarray                      # (H, W, 4) uint8, colour premultiplied by alpha
    face_masks: tuple[np.ndarray, ...]    # per face: (H, W) uint8, 255 where visible
    face_self_visible: tuple[float, ...]  # per face: visible fraction within the sprite itself

    @classmethod
    def of(cls, sprite: Sprite) -> "SpritePixels":
        # OpenCV's premultiplication rounds as (c * a + 127) // 255, exactly.
        bgra = cv2.cvtColor(cv2.cvtColor(sprite.rgba, cv2.COLOR_RGBA2BGRA), cv2.COLOR_RGBA2mRGBA)
        masks = tuple(face.visible.astype(np.uint8) * 255 for face in sprite.faces)
        visible = tuple(min(1.0, float(face.visible.sum()) / max(face.area_px, 1e-9)) for face in sprite.faces)
        record = dataclasses.replace(sprite, rgba=_NO_PIXELS, depth=_NO_DEPTH, faces=tuple(
            dataclasses.replace(face, visible=_NO_MASK) for face in sprite.faces))
        return cls(record, bgra, masks, visible)

    def nbytes(self) -> int:
        """Bytes held: the warp-ready pixels and masks (and the small record)."""
        return sprite_bytes(self.sprite) + array_bytes(self.bgra, *self.face_masks)


_NO_PIXELS, _NO_DEPTH, _NO_MASK = np.zeros((0, 0, 4), np.uint8), np.zeros((0, 0), np.float32), np.zeros((0, 0), bool)


@dataclass(frozen=True, eq=False)
class Prepared:
    """A sprite warped to its image scale on a local canvas whose pixel (0, 0) lands on image pixel ``origin``.

    ``A_local_sprite`` includes a random sub-pixel phase, so integer ``origin`` still places the sprite
    anywhere; ``A_img_sprite`` is then ``A_local_sprite`` shifted by ``origin``.
    """

    sprite: Sprite
    A_local_sprite: np.ndarray       # (2, 3)
    bgra: np.ndarray                 # (h, w, 4) float32, premultiplied, 0..1
    silhouette: np.ndarray           # (h, w) bool: warped alpha >= 1/2, the pixels the object owns
    face_masks: tuple[np.ndarray, ...]  # per sprite face: (h, w) bool, its visible pixels warped
    face_self_visible: tuple[float, ...]  # per face: visible fraction within the sprite itself
    distance_m: float                # where it is placed (paste order: far first)
    key: str = ""                    # the sprite's cache key (records name what each image reused)


def prepare(pixels: SpritePixels, scale: float, distance_m: float, rng: np.random.Generator,
            key: str = "") -> Prepared:
    """Warp a sprite by ``scale`` onto a local canvas, to be pasted at ``distance_m``; ``key`` names it."""
    h, w = pixels.bgra.shape[:2]
    phase = rng.uniform(0.0, 1.0, 2)
    # Sprite pixel (u, v) -> local pixel: the sprite's outer pixel edge (-1/2) lands at MARGIN_PX + phase.
    offset = MARGIN_PX + phase + 0.5 * scale - 0.5
    A_local_sprite = affine_similarity(scale, 0.0, tuple(offset))
    size = (int(math.ceil(w * scale + phase[0])) + 2 * MARGIN_PX, int(math.ceil(h * scale + phase[1])) + 2 * MARGIN_PX)
    warped = cv2.warpAffine(pixels.bgra, A_local_sprite, size, flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)
    warped *= 1.0 / 255.0
    masks = tuple(cv2.warpAffine(m, A_local_sprite, size, flags=cv2.INTER_LINEAR) >= 128 for m in pixels.face_masks)
    return Prepared(pixels.sprite, A_local_sprite, warped, warped[..., 3] >= 0.5, masks, pixels.face_self_visible,
                    float(distance_m), key)


def _window(origin: tuple[int, int], shape: tuple[int, int], size: tuple[int, int]):
    """Slices of the image and of a local canvas at ``origin`` that overlap, or None when disjoint."""
    (x0, y0), (h, w), (width, height) = origin, shape, size
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x0 + w, width), min(y0 + h, height)
    if ix0 >= ix1 or iy0 >= iy1:
        return None
    return (slice(iy0, iy1), slice(ix0, ix1)), (slice(iy0 - y0, iy1 - y0), slice(ix0 - x0, ix1 - x0))


def _overlap(a: Prepared, oa: tuple[int, int], b: Prepared, ob: tuple[int, int]) -> float:
    """The larger of the two fractions of each silhouette covered by the other (0 when apart)."""
    (ha, wa), (hb, wb) = a.silhouette.shape, b.silhouette.shape
    x0, y0 = max(oa[0], ob[0]), max(oa[1], ob[1])
    x1, y1 = min(oa[0] + wa, ob[0] + wb), min(oa[1] + ha, ob[1] + hb)
    if x0 >= x1 or y0 >= y1:
        return 0.0
    sa = a.silhouette[y0 - oa[1]:y1 - oa[1], x0 - oa[0]:x1 - oa[0]]
    sb = b.silhouette[y0 - ob[1]:y1 - ob[1], x0 - ob[0]:x1 - ob[0]]
    inter = float(np.count_nonzero(sa & sb))
    return inter / max(1, min(np.count_nonzero(a.silhouette), np.count_nonzero(b.silhouette)))


def place(prepared: list[Prepared], size: tuple[int, int], max_overlap: float, rng: np.random.Generator,
          tries: int = 20) -> list[tuple[Prepared, tuple[int, int]]]:
    """Positions for the objects, in the given order: each centre falls uniformly in the image and a
    position is redrawn (up to ``tries`` times, else the object is dropped) while the object would
    overlap an already placed one by more than ``max_overlap`` of either silhouette."""
    width, height = size
    placed: list[tuple[Prepared, tuple[int, int]]] = []
    for p in prepared:
        h, w = p.silhouette.shape
        for _ in range(tries):
            origin = (int(rng.integers(width)) - w // 2, int(rng.integers(height)) - h // 2)
            if all(_overlap(p, origin, q, oq) <= max_overlap for q, oq in placed):
                placed.append((p, origin))
                break
    return placed


def _feather(bgra: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Soften the edge inside the silhouette: alpha times a blurred copy of itself."""
    return bgra * cv2.GaussianBlur(bgra[..., 3], (0, 0), float(rng.uniform(0.7, 2.0)))[..., None]


def _motion(bgra: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Blur the premultiplied sprite along a random line of 3..9 px (the object moved while exposed)."""
    length = int(rng.integers(3, 10))
    angle = float(rng.uniform(0, 180))
    kernel = np.zeros((length, length), np.float32)
    c = (length - 1) / 2
    dx, dy = math.cos(math.radians(angle)) * c, math.sin(math.radians(angle)) * c
    cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1)
    return cv2.filter2D(bgra, -1, kernel / kernel.sum(), borderType=cv2.BORDER_CONSTANT)


def _poisson(image: np.ndarray, p: Prepared, origin: tuple[int, int]) -> None:
    """Poisson (seamless) cloning of the sprite into ``image`` in place (OpenCV's normal clone).

    The clone differs from plain pasting by a membrane: the harmonic function that takes the seam's
    colour difference to zero across the object. Being smooth, it is solved on a grid at most
    ``POISSON_GRID_PX`` across and upsampled (an exact solve on a 200 px sprite costs 20 ms).
    Normal cloning takes the object's low frequencies from the background, which can wash a plain
    object out entirely (a grey ball on grey wood: a label nobody could see), so the membrane is applied
    in a band inside the silhouette's edge -- where the seam would be -- and fades out over a quarter of
    the silhouette's inradius (at least 3 px). The destination is the sprite's whole canvas, padded by
    reflection where it leaves the image, so an object cut by the border is cloned like any other.
    """
    height, width = image.shape[:2]
    h, w = p.silhouette.shape
    x0, y0 = origin
    pad = (max(0, -y0), max(0, y0 + h - height), max(0, -x0), max(0, x0 + w - width))
    crop = image[max(0, y0):min(height, y0 + h), max(0, x0):min(width, x0 + w)]
    dst = cv2.copyMakeBorder(crop, *pad, cv2.BORDER_REFLECT101)
    pasted = dst.astype(np.float32)
    pasted *= 1.0 - p.bgra[..., 3:4]
    pasted += p.bgra[..., :3] * 255.0
    mask = p.silhouette.astype(np.uint8) * 255
    factor = max(1, math.ceil(max(h, w) / POISSON_GRID_PX))
    size = (max(3, w // factor), max(3, h // factor))
    src_small = cv2.resize(cv2.convertScaleAbs(pasted), size, interpolation=cv2.INTER_AREA)
    dst_small = cv2.resize(dst, size, interpolation=cv2.INTER_AREA)
    mask_small = np.where(cv2.resize(mask, size, interpolation=cv2.INTER_AREA) >= 128, 255, 0).astype(np.uint8)
    bx, by, bw, bh = cv2.boundingRect(mask_small[1:-1, 1:-1])  # OpenCV ignores the outermost ring
    if bw >= 3 and bh >= 3:  # else too thin for the grid (a cable): no seam worth solving, pasted as it is
        centre = (bx + 1 + bw // 2, by + 1 + bh // 2)
        cloned = cv2.seamlessClone(src_small, dst_small, mask_small.copy(), centre, cv2.NORMAL_CLONE)  # writes the mask
        membrane = cv2.resize(cloned.astype(np.float32) - src_small, (w, h), interpolation=cv2.INTER_LINEAR)
        inside = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
        band = max(3.0, 0.25 * float(inside.max()))
        fade = (1.0 - np.minimum(inside, band) / band) * p.silhouette
        membrane *= fade[..., None]
        pasted += membrane
    out = cv2.convertScaleAbs(pasted)
    window = _window(origin, (h, w), (width, height))
    if window is not None:
        img_win, local_win = window
        image[img_win] = out[local_win]


def _paste(image: np.ndarray, owner: np.ndarray, index: int, p: Prepared, origin: tuple[int, int],
           blend: str, rng: np.random.Generator) -> None:
    """Paste one prepared sprite (in place) and mark the pixels it now owns."""
    window = _window(origin, p.silhouette.shape, (image.shape[1], image.shape[0]))
    if window is None:
        return
    img_win, local_win = window
    if blend == "poisson":
        _poisson(image, p, origin)
    elif blend == "none":  # hard edge: the straight colour wherever the object owns the pixel
        local, silhouette = p.bgra[local_win], p.silhouette[local_win]
        colour = cv2.convertScaleAbs(local[..., :3] / np.maximum(local[..., 3:4], 1e-6), alpha=255.0)
        image[img_win] = np.where(silhouette[..., None], colour, image[img_win])
    else:
        if blend == "feather":
            bgra = _feather(p.bgra, rng)
        elif blend == "motion":
            bgra = _motion(p.bgra, rng)
        else:
            raise ValueError(f"unknown blend mode {blend!r}")
        local = bgra[local_win]
        out = image[img_win].astype(np.float32)
        out *= 1.0 - local[..., 3:4]
        out += local[..., :3] * 255.0
        image[img_win] = cv2.convertScaleAbs(out)  # rounded to the nearest level, within 0..255
    owner[img_win][p.silhouette[local_win]] = index


def composite(background: np.ndarray, placed: list[tuple[Prepared, tuple[int, int]]], blends: list[str],
              min_visible: float, rng: np.random.Generator) -> tuple[np.ndarray, list[Label]]:
    """Paste ``placed`` objects far to near on a copy of ``background``; return the image and its labels.

    ``blends[k]`` is the blend mode of ``placed[k]``. A face is labelled when it is seen, its visibility is
    at least ``min_visible`` and its centre lies inside the image.
    """
    image = background.copy()
    height, width = image.shape[:2]
    owner = np.full((height, width), -1, np.int16)
    order = sorted(range(len(placed)), key=lambda k: -placed[k][0].distance_m)
    for k in order:
        p, origin = placed[k]
        _paste(image, owner, k, p, origin, blends[k], rng)
    labels = []
    for k in order:
        p, origin = placed[k]
        A_img_sprite = p.A_local_sprite + np.array([[0, 0, origin[0]], [0, 0, origin[1]]], dtype=np.float64)
        window = _window(origin, p.silhouette.shape, (width, height))
        for face, mask, self_visible in zip(p.sprite.faces, p.face_masks, p.face_self_visible):
            total = np.count_nonzero(mask)
            seen = 0 if window is None else np.count_nonzero(mask[window[1]] & (owner[window[0]] == k))
            visibility = self_visible * seen / total if total else 0.0
            if seen == 0 or visibility < min_visible:
                continue
            rbox = transform_rbox(face.rbox, A_img_sprite)
            if -0.5 <= rbox[0] <= width - 0.5 and -0.5 <= rbox[1] <= height - 0.5:
                polygon = affine_points(face.polygon_px, A_img_sprite)
                labels.append(Label(p.sprite.object, face.name, face.shape, rbox, polygon, float(visibility), p.key))
    return image, labels
