"""``synthgen show OUT``: a contact sheet of a dataset's images with their labels drawn on them.

Ellipses are drawn in pink and rectangles in yellow (the rbox itself: for an ellipse the inscribed
ellipse, for a rectangle its four sides), with a dot at the centre and the visibility in per cent; a
label flagged ignore (``render --partly-seen ignore``) in grey.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from synthgen.dataset.coco import is_ignored, read_coco
from synthgen.dataset.config import SPLITS
from synthgen.dataset.validate import dataset_folder
from synthgen.errors import UserError, warn
from synthgen.pictures import SHAPE_COLOURS_BGR, PictureError, read_picture, write_png
from synthgen.geometry import affine_similarity, ellipse_to_polygon, rbox_to_polygon, transform_rbox

TILE_WIDTH = 320
IGNORED_BGR = (150, 150, 150)


def _draw_tile(image: np.ndarray, annotations: list[dict], title: str) -> np.ndarray:
    """The image scaled to TILE_WIDTH with its labels drawn (labels scaled by the same similarity)."""
    h, w = image.shape[:2]
    scale = TILE_WIDTH / w
    tile_h = round(h * scale)
    tile = cv2.resize(image, (TILE_WIDTH, tile_h), interpolation=cv2.INTER_AREA)
    # pixel-centre convention: the image extent [-1/2, w - 1/2] maps onto [-1/2, TILE_WIDTH - 1/2]
    A = affine_similarity(scale, 0.0, (0.5 * scale - 0.5, 0.5 * scale - 0.5))
    for a in annotations:
        rbox = transform_rbox(a["rbox"], A)
        outline = ellipse_to_polygon(rbox, 64) if a["shape"] == "ellipse" else rbox_to_polygon(rbox)
        colour = IGNORED_BGR if is_ignored(a) else SHAPE_COLOURS_BGR[a["shape"]]
        cv2.polylines(tile, [np.round(outline * 16).astype(np.int32)], True, colour, 1, cv2.LINE_AA, shift=4)
        centre = tuple(int(round(v)) for v in rbox[:2])
        cv2.circle(tile, centre, 2, colour, -1, cv2.LINE_AA)
        cv2.putText(tile, f"{100 * a['visibility']:.0f}", (centre[0] + 3, centre[1] - 3), cv2.FONT_HERSHEY_SIMPLEX,
                    0.3, colour, 1, cv2.LINE_AA)
    cv2.putText(tile, title, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def show(out: Path, n: int = 16, sheet: Path = Path("sheet.png")) -> Path:
    """Draw ``n`` images of the dataset in ``out`` (spread evenly over all splits) into ``sheet`` (PNG).

    Labels that cannot be drawn (a non-finite rbox) and images that cannot be read are left out with one
    warning each, so the sheet still shows what is there; ``synthgen validate`` lists such problems.
    """
    out, sheet = dataset_folder(out), Path(sheet)
    if n < 1:
        raise UserError(f"--n must be at least 1 (got {n})")
    if sheet.is_dir() or sheet.suffix.lower() != ".png":
        raise UserError(f"--out {sheet} must be a .png file name (it is {'a folder' if sheet.is_dir() else 'not .png'}),"
                        f" e.g. {sheet / 'sheet.png' if sheet.is_dir() else sheet.with_suffix('.png')}")
    items = []
    for split in SPLITS:
        path = out / "annotations" / f"instances_{split}.json"
        if path.is_file():
            doc = read_coco(path)
            anns: dict[int, list] = {im["id"]: [] for im in doc["images"]}
            for a in doc["annotations"]:
                anns[a["image_id"]].append(a)
            items += [(split, im, anns[im["id"]]) for im in doc["images"]]
    if not items:
        raise UserError(f"{out} holds no annotated images (no annotations/instances_*.json): render it first")
    picks = sorted(set(np.linspace(0, len(items) - 1, min(n, len(items))).round().astype(int).tolist()))
    tiles, unreadable, undrawable = [], [], 0
    for k in picks:
        split, im, anns = items[k]
        drawable = [a for a in anns if np.all(np.isfinite(np.asarray(a.get("rbox", []), dtype=float)))
                    and len(a.get("rbox", [])) == 5]
        undrawable += len(anns) - len(drawable)
        try:
            image = read_picture(out / "images" / split / im["file_name"])
        except PictureError as exc:
            unreadable.append(f"{split}/{im['file_name']} ({exc})")
            continue
        tiles.append(_draw_tile(image, drawable, f"{split}/{im['file_name']}"))
    if undrawable:
        warn(f"left {undrawable} labels with a malformed rbox off the sheet: run 'synthgen validate {out}'")
    if unreadable:
        warn(f"left {len(unreadable)} unreadable images off the sheet (first: {unreadable[0]}): "
             f"run 'synthgen validate {out}'")
    if not tiles:
        raise UserError(f"none of the {len(picks)} images picked from {out} can be read: run 'synthgen validate {out}'")
    cols = math.ceil(math.sqrt(len(tiles)))
    rows = math.ceil(len(tiles) / cols)
    th = max(t.shape[0] for t in tiles)
    canvas = np.zeros((rows * th, cols * TILE_WIDTH, 3), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        canvas[r * th:r * th + t.shape[0], c * TILE_WIDTH:(c + 1) * TILE_WIDTH] = t
    write_png(sheet, canvas)
    return sheet
