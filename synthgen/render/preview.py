"""Pictures of sprites with their labels, to check a render by eye."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from synthgen.geometry import rbox_to_polygon
from synthgen.pictures import SHAPE_COLOURS_BGR, write_png
from synthgen.render.sprites import Sprite

_SUBPIXEL_BITS = 4


def _checkerboard(height: int, width: int, cell: int = 8) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width]
    light = ((yy // cell + xx // cell) % 2).astype(bool)
    board = np.full((height, width, 3), 90, np.uint8)
    board[light] = 150
    return board


def sprite_picture(sprite: Sprite, min_size: int = 256) -> np.ndarray:
    """BGR image of ``sprite`` over a checkerboard, scaled up to ``min_size``, with its labels drawn:
    each face's outline (polygon), its rbox (thin), its centre, and its visible pixels tinted."""
    scale = max(1, int(np.ceil(min_size / max(sprite.rgba.shape[:2]))))
    rgba = np.repeat(np.repeat(sprite.rgba, scale, axis=0), scale, axis=1).astype(np.float32)
    alpha = rgba[..., 3:] / 255.0
    board = _checkerboard(*rgba.shape[:2]).astype(np.float32)
    image = np.ascontiguousarray((rgba[..., 2::-1] * alpha + board * (1 - alpha)).astype(np.uint8))

    def pixels(points):  # sprite pixel coordinates -> fixed-point coordinates of the scaled picture
        return np.round(((np.asarray(points) + 0.5) * scale - 0.5) * (1 << _SUBPIXEL_BITS)).astype(np.int32)

    for k, face in enumerate(sprite.faces):
        colour = SHAPE_COLOURS_BGR[face.shape]
        visible = np.repeat(np.repeat(face.visible, scale, axis=0), scale, axis=1)
        image[visible] = (0.6 * image[visible] + 0.4 * np.array(colour)).astype(np.uint8)
        cv2.polylines(image, [pixels(face.polygon_px)], True, colour, 2, cv2.LINE_AA, _SUBPIXEL_BITS)
        cv2.polylines(image, [pixels(rbox_to_polygon(face.rbox))], True, colour, 1, cv2.LINE_AA, _SUBPIXEL_BITS)
        centre = tuple(int(c) for c in pixels(face.rbox[:2]))
        cv2.drawMarker(image, centre, colour, cv2.MARKER_CROSS, 3 * scale, 1, cv2.LINE_AA)
        text = f"{face.name} {face.visible_fraction:.2f}"
        cv2.putText(image, text, (4, 14 + 14 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1,
                    cv2.LINE_AA)
    return image


def draw_sprites(sprites: Sequence[Sprite], path: str | Path, columns: int = 4, cell: int = 256) -> Path:
    """Write a PNG contact sheet of ``sprites`` with their labels (one :func:`sprite_picture` per cell)."""
    if not sprites:
        raise ValueError("no sprites to draw")
    rows = (len(sprites) + columns - 1) // columns
    cols = min(columns, len(sprites))
    sheet = np.full((rows * cell, cols * cell, 3), 40, np.uint8)
    for k, sprite in enumerate(sprites):
        picture = sprite_picture(sprite, cell)
        f = min(1.0, cell / max(picture.shape[:2]))
        picture = cv2.resize(picture, None, fx=f, fy=f, interpolation=cv2.INTER_AREA) if f < 1 else picture
        r, c = divmod(k, columns)
        h, w = picture.shape[:2]
        sheet[r * cell:r * cell + h, c * cell:c * cell + w] = picture
    write_png(path, sheet)
    return Path(path)


def draw_sprite(sprite: Sprite, path: str | Path, min_size: int = 256) -> Path:
    """Write a PNG of one sprite with its labels."""
    write_png(path, sprite_picture(sprite, min_size))
    return Path(path)
