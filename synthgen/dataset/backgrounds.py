"""Backgrounds the objects are pasted on: procedural demo table tops, imported photos or video frames.

A background folder is a flat folder of images. ``demo_backgrounds`` fills one with procedural table tops
(wood grain, laminate, cloth, a cluttered desk) so the pipeline runs without captured photos;
``import_backgrounds`` takes a folder of photos or a video -- the captured backgrounds of the paper --
samples frames, resizes them and drops near-duplicate video frames by their difference hash (dHash).
Every readable photo is kept (near-duplicates of each other, such as one table at two exposures, are
named in a warning); photos smaller than :data:`MIN_SHORT_SIDE` are refused, and ones smaller than a
VGA frame are kept with a warning that renders will upscale them.

At render time :class:`BackgroundSet` lists the usable images once (a corrupt, truncated or tiny one
is skipped with a warning) and :meth:`BackgroundSet.split` gives each dataset split its own backgrounds -- near-duplicates
always together, so no test image shows a train background -- and :func:`background_view` cuts a random
view of one to the camera's size, upscaling a small photo by at most :data:`MAX_UPSCALE`.

What synthgen draws itself (demo table tops, the tops ``render`` mixes in, ``capture-sim``'s cell views) carries
:data:`DRAWN_MARK` in a JPEG comment: ``render`` mixes procedural tops in among photos by default, never among
its own drawings (:func:`table_top_share`).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from synthgen import atomic
from synthgen.errors import UserError, output_folder, warn
from synthgen.pictures import IMAGE_SUFFIXES, PictureError, image_files, picture_size, read_picture
from synthgen.memory import BACKGROUND_BUDGET_BYTES, BoundedCache
from synthgen.progress import progress

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
DEMO_KINDS = ("wood", "laminate", "cloth", "desk")
MIN_SIDE = 32      # px: a smaller image holds too little table to cut views from
MAX_DEMO_SIDE = 4096  # px: a procedural table top this large already takes about a GB to draw
#: Photos with a shorter side below this are refused: too small to show a table at any camera size.
MIN_SHORT_SIDE = 128
#: Photos with a shorter side below this are kept with a warning: renders of 640 x 480 upscale them.
SMALL_SHORT_SIDE = 480
#: dHash bits within which two images count as near-duplicates (one scene).
DUPLICATE_BITS = 6
#: A background view is never magnified more than this (small photos are cropped less).
MAX_UPSCALE = 2.5
#: ``render --procedural-backgrounds``' default where the backgrounds are photos.
PHOTO_TABLE_TOP_SHARE = 0.5
#: The comment that marks a background synthgen drew, and how far into the file it is looked for.
DRAWN_MARK = b"synthgen: drawn background"
HEADER_BYTES = 256
_DRAWN_SEGMENT = b"\xff\xfe" + (len(DRAWN_MARK) + 2).to_bytes(2, "big") + DRAWN_MARK  # a JPEG COM segment


def _skipped(what: str, skipped: list[tuple[Path, str]]) -> None:
    """One warning line for the images a scan or an import leaves out, with the first few reasons."""
    if skipped:
        shown = "; ".join(f"{p.name}: {why}" for p, why in skipped[:3])
        more = f"; and {len(skipped) - 3} more" if len(skipped) > 3 else ""
        warn(f"skipping {len(skipped)} unusable {what}: {shown}{more}")


def _usable(path: Path, flags: int) -> tuple[np.ndarray | None, str | None]:
    """``(image, None)`` for a usable background file, ``(None, why)`` for one to skip (the size is read from
    the header first: OpenCV cannot decode a tiny image at reduced size)."""
    try:
        width, height = picture_size(path)
        if min(width, height) < MIN_SIDE:
            return None, f"{width}x{height} px, smaller than {MIN_SIDE}x{MIN_SIDE}"
        return read_picture(path, flags), None
    except PictureError as exc:
        return None, str(exc)
    except OSError:  # Pillow cannot identify it: let the decoder say why
        try:
            read_picture(path, flags)
        except PictureError as exc:
            return None, str(exc)
        return None, "not an image Pillow can read"


def listing(items: list[str], most: int = 4) -> str:
    """``a, b, c, d and 7 more``: a warning's list, kept to one readable line."""
    shown = ", ".join(items[:most])
    return shown + (f" and {len(items) - most} more" if len(items) > most else "")



# --------------------------------------------------------------------------------------------------
# Procedural demo table tops


def _fractal_noise(rng: np.random.Generator, shape: tuple[int, int], base_cells: int, octaves: int) -> np.ndarray:
    """Smooth value noise in [-1, 1]: random grids upsampled bicubically, halving amplitude per octave."""
    h, w = shape
    total = np.zeros(shape, np.float32)
    amplitude, norm = 1.0, 0.0
    for octave in range(octaves):
        cells = base_cells * 2 ** octave
        grid = rng.standard_normal((max(2, round(cells * h / w)) + 1, cells + 1)).astype(np.float32)
        total += amplitude * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        norm += amplitude
        amplitude *= 0.5
    total /= norm
    return np.clip(total / (np.abs(total).max() + 1e-6), -1.0, 1.0)


def _lerp_colours(t: np.ndarray, dark: np.ndarray, light: np.ndarray) -> np.ndarray:
    """Per-pixel mix of two BGR colours by ``t`` in [0, 1] -> float32 (H, W, 3) in 0..255."""
    t = np.clip(t, 0.0, 1.0)[..., None]
    return (dark * (1.0 - t) + light * t).astype(np.float32)


def _wood(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Planks with grain lines bent by low-frequency noise, each plank its own tone."""
    h, w = shape
    plank = rng.uniform(0.12, 0.3) * min(h, w)
    angle = rng.choice([0.0, np.pi / 2]) + rng.uniform(-0.08, 0.08)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    across = xx * np.cos(angle) + yy * np.sin(angle)       # across the planks; grain runs along them
    plank_id = np.floor(across / plank)
    warp = _fractal_noise(rng, shape, 3, 4) * rng.uniform(8, 25)
    grain = np.sin((across + warp + plank_id * 37.0) * rng.uniform(0.15, 0.45))
    knots = _fractal_noise(rng, shape, 6, 3)
    t = 0.55 + 0.2 * grain + 0.15 * knots
    tone = rng.uniform(-0.12, 0.12, size=int(plank_id.max() - plank_id.min()) + 1)
    t += tone[(plank_id - plank_id.min()).astype(int)]
    dark = np.array(rng.choice([[20, 45, 90], [30, 60, 110], [15, 30, 60], [60, 90, 140]]), np.float32)
    light = np.clip(dark * rng.uniform(1.6, 2.2) + 20, 0, 255)
    img = _lerp_colours(t, dark, light)
    seam = np.abs(across / plank - np.round(across / plank)) * plank < 1.2
    img[seam] *= 0.55
    return img


def _laminate(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A plain plastic surface: one colour, faint mottling and speckle."""
    base = np.array(rng.choice([[235, 235, 235], [200, 205, 210], [170, 190, 205], [60, 60, 60],
                                [140, 150, 150], [210, 225, 235]]), np.float32)
    base = np.clip(base + rng.uniform(-15, 15, 3), 0, 255)
    mottle = _fractal_noise(rng, shape, 4, 5) * rng.uniform(4, 12)
    speckle = (rng.random(shape) < rng.uniform(0.002, 0.02)) * rng.uniform(-40, 40)
    return base[None, None, :] + (mottle + speckle)[..., None].astype(np.float32)


def _cloth(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A woven table cloth: warp and weft threads, optionally a plaid of coloured stripes, soft folds."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    period = rng.uniform(2.5, 6.0)
    weave = np.sin(2 * np.pi * xx / period) * np.sin(2 * np.pi * yy / period)
    colour_a = rng.uniform(30, 220, 3).astype(np.float32)
    img = colour_a[None, None, :] * (1.0 + 0.08 * weave[..., None])
    if rng.random() < 0.6:                                   # plaid
        colour_b = rng.uniform(30, 220, 3).astype(np.float32)
        stripe = rng.uniform(20, 70)
        band = ((np.floor(xx / stripe) + np.floor(yy / stripe)) % 2 == 0)[..., None]
        img = np.where(band, 0.5 * (img + colour_b * (1.0 + 0.08 * weave[..., None])), img)
    folds = _fractal_noise(rng, shape, 2, 3)
    return img * (1.0 + 0.18 * folds[..., None])


def _desk(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A cluttered desk: a wood or laminate top with papers, sticky notes, pens and cables on it."""
    h, w = shape
    img = (_wood if rng.random() < 0.5 else _laminate)(rng, shape)
    shadow = np.zeros(shape, np.float32)
    layer = img.copy()
    for _ in range(int(rng.integers(4, 12))):
        kind = rng.choice(["paper", "note", "pen", "cable"])
        centre = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        angle = float(rng.uniform(0, 180))
        if kind in ("paper", "note"):
            side = min(h, w) * (rng.uniform(0.25, 0.5) if kind == "paper" else rng.uniform(0.06, 0.12))
            size = (side, side * (1.41 if kind == "paper" else 1.0))
            colour = (rng.uniform(225, 250, 3) if kind == "paper"
                      else np.array(rng.choice([[120, 240, 250], [200, 160, 250], [150, 250, 160]])))
            poly = cv2.boxPoints((centre, size, angle)).astype(np.int32)
            cv2.fillConvexPoly(shadow, poly + 4, 1.0)
            cv2.fillConvexPoly(layer, poly, [float(c) for c in colour])
            if kind == "paper":                               # lines of "text"
                for k in range(int(rng.integers(5, 15))):
                    frac = -0.4 + 0.8 * k / 15
                    a = np.deg2rad(angle)
                    ox, oy = np.cos(a + np.pi / 2) * frac * size[1], np.sin(a + np.pi / 2) * frac * size[1]
                    dx, dy = np.cos(a) * 0.35 * size[0], np.sin(a) * 0.35 * size[0]
                    p0 = (int(centre[0] + ox - dx), int(centre[1] + oy - dy))
                    p1 = (int(centre[0] + ox + dx * rng.uniform(0.3, 1.0)), int(centre[1] + oy + dy))
                    cv2.line(layer, p0, p1, (90, 90, 90), 1, cv2.LINE_AA)
        elif kind == "pen":
            length = min(h, w) * rng.uniform(0.15, 0.3)
            a = np.deg2rad(angle)
            p0 = (int(centre[0] - np.cos(a) * length / 2), int(centre[1] - np.sin(a) * length / 2))
            p1 = (int(centre[0] + np.cos(a) * length / 2), int(centre[1] + np.sin(a) * length / 2))
            thick = int(rng.integers(5, 10))
            cv2.line(shadow, (p0[0] + 3, p0[1] + 3), (p1[0] + 3, p1[1] + 3), 1.0, thick)
            cv2.line(layer, p0, p1, [float(c) for c in rng.uniform(0, 200, 3)], thick, cv2.LINE_AA)
        else:
            pts = np.cumsum(rng.normal(0, min(h, w) * 0.06, (12, 2)), axis=0) + centre
            cv2.polylines(shadow, [(pts + 3).astype(np.int32)], False, 1.0, 6)
            cv2.polylines(layer, [pts.astype(np.int32)], False, [float(c) for c in rng.uniform(0, 60, 3)], 5,
                          cv2.LINE_AA)
    shadow = cv2.GaussianBlur(shadow, (0, 0), 4)[..., None]
    changed = np.any(layer != img, axis=2, keepdims=True)
    img = img * (1.0 - 0.35 * shadow)
    return np.where(changed, layer, img)


_GENERATORS = {"wood": _wood, "laminate": _laminate, "cloth": _cloth, "desk": _desk}


def demo_background(kind: str, size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """One procedural table top of ``kind`` as BGR uint8 (height, width = ``size``[::-1]).

    A photo-like finish is applied to every kind: uneven illumination (a broad gradient and vignette),
    a slight defocus blur and sensor noise.
    """
    width, height = size
    img = _GENERATORS[kind](rng, (height, width))
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    gx, gy = rng.uniform(-0.25, 0.25, 2)
    light = 1.0 + gx * (xx / width - 0.5) + gy * (yy / height - 0.5)
    r2 = ((xx - width / 2) / width) ** 2 + ((yy - height / 2) / height) ** 2
    light *= 1.0 - rng.uniform(0.1, 0.4) * r2
    img = img * light[..., None] * rng.uniform(0.75, 1.1)
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.4, 1.0))
    img = img + rng.normal(0.0, rng.uniform(1.0, 3.0), img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def demo_backgrounds(out: Path, n: int = 24, size: tuple[int, int] = (960, 720), seed: int = 0,
                     if_empty: bool = False) -> list[Path]:
    """Write ``n`` procedural table tops (the kinds in turn) to ``out`` as JPEGs; return their paths.

    Background j is drawn from ``default_rng([seed, j])`` alone. With ``if_empty`` nothing is written
    when ``out`` already holds images (``make dataset`` uses this to fill an empty default folder).
    """
    if n < 1:
        raise UserError(f"--n must be at least 1 (got {n})")
    if min(size) < MIN_SIDE or max(size) > MAX_DEMO_SIDE:
        raise UserError(f"--size {size[0]}x{size[1]} is out of range: each side must lie in {MIN_SIDE}..{MAX_DEMO_SIDE} "
                        "pixels, e.g. 960x720")
    out = output_folder(out)
    if if_empty and out.is_dir() and image_files(out):
        return []
    with atomic.all_or_nothing(out) as written:
        for j in progress(range(n), total=n, desc="demo backgrounds", unit="img"):
            kind = DEMO_KINDS[j % len(DEMO_KINDS)]
            img = demo_background(kind, size, np.random.default_rng([seed, j]))
            path = out / f"demo-{kind}-{j:03d}.jpg"
            atomic.write_bytes(path, encode_jpeg(img, drawn=True))
            written.append(path)
    return written


def table_tops(folder: Path, prefix: str, seed: list[int], n: int, size: tuple[int, int]) -> "BackgroundSet":
    """``n`` procedural table tops at ``size`` (the kinds in turn; top ``j`` named ``PREFIX-KIND-j`` and drawn
    from ``default_rng([*seed, j])``) as a :class:`BackgroundSet`: JPEGs in ``folder``, each written once
    (atomically) and reused by later renders and by every worker."""
    folder.mkdir(parents=True, exist_ok=True)
    paths, hashes = [], []
    for j in range(n):
        kind = DEMO_KINDS[j % len(DEMO_KINDS)]
        path = folder / f"{prefix}-{kind}-{j:03d}.jpg"
        if not path.is_file():
            top = demo_background(kind, size, np.random.default_rng([*seed, j]))
            atomic.write_bytes(path, encode_jpeg(top, drawn=True))
        paths.append(path)
        hashes.append(dhash(read_picture(path, cv2.IMREAD_REDUCED_GRAYSCALE_4)))
    return BackgroundSet(tuple(paths), tuple(hashes), (size,) * n)


# --------------------------------------------------------------------------------------------------
# Importing captured photos or a video


def dhash(img: np.ndarray, hash_size: int = 8) -> int:
    """Difference hash: the signs of horizontal brightness steps on a (hash_size+1) x hash_size thumbnail."""
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    thumb = cv2.resize(grey, (hash_size + 1, hash_size), interpolation=cv2.INTER_AREA).astype(np.int16)
    bits = (thumb[:, 1:] > thumb[:, :-1]).ravel()
    return int(sum(1 << k for k, b in enumerate(bits) if b))


def _resize_short_side(img: np.ndarray, short_side: int) -> np.ndarray:
    """Scale so the shorter side is ``short_side`` px (never upscales)."""
    h, w = img.shape[:2]
    scale = short_side / min(h, w)
    if scale >= 1.0:
        return img
    return cv2.resize(img, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)


def _video_frames(path: Path, every: int):
    """Every ``every``-th frame of a video, decoded in order."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's own lines; a failure is our one error line
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UserError(f"cannot open video {path}: is it a video file OpenCV can read (mp4, avi, mov)?")
    try:
        k = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if k % every == 0:
                yield f"{path.stem}-f{k:06d}", frame
            k += 1
    finally:
        cap.release()


def _photos(folder: Path, skipped: list[tuple[Path, str]]):
    """The usable photos of a folder; corrupt, truncated and tiny ones are added to ``skipped``."""
    for p in image_files(folder):
        img, why = _usable(p, cv2.IMREAD_COLOR)
        if img is None:
            skipped.append((p, why))
            continue
        yield p.stem, img


def import_backgrounds(source: Path, out: Path, short_side: int = 720, every: int = 15,
                       max_hamming: int = DUPLICATE_BITS, limit: int | None = None) -> list[Path]:
    """Import captured backgrounds from a folder of photos or a video into ``out``; return new paths.

    Each image is scaled so its shorter side is at most ``short_side`` px. Video: every ``every``-th
    frame is sampled, and one whose dHash is within ``max_hamming`` bits of an image already kept (in
    this import or in ``out``) is dropped as a near-duplicate. Photos: each readable one is kept unless
    ``out`` already holds it (its name, within ``max_hamming`` bits) or its shorter side is below
    :data:`MIN_SHORT_SIDE`; near-duplicates among them and small ones are named in warnings. Nothing is
    written unless at least one image survives.
    """
    source = Path(source)
    if not source.exists():
        raise UserError(f"background source {source} does not exist: pass a folder of photos or a video file")
    for flag, value, lowest in (("--every", every, 1), ("--short-side", short_side, MIN_SIDE),
                                ("--max-hamming", max_hamming, 0), ("--limit", 1 if limit is None else limit, 1)):
        if value < lowest:
            raise UserError(f"{flag} {value} is too small: use at least {lowest}")
    out = output_folder(out)
    skipped: list[tuple[Path, str]] = []
    photos = source.is_dir()
    if photos:
        if not image_files(source):
            raise UserError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {source}: pass a folder of photos "
                            "or a video file")
        frames = _photos(source, skipped)
    elif source.suffix.lower() in VIDEO_SUFFIXES:
        frames = _video_frames(source, every)
    else:
        raise UserError(f"{source} is neither a folder of photos nor a video ({', '.join(VIDEO_SUFFIXES)})")
    existing: dict[str, int] = {}  # name -> dHash of the images already in out
    if out.is_dir():
        for p in image_files(out):
            img = cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_4)
            if img is not None:
                existing[p.stem] = dhash(img)
    kept: dict[str, int] = dict(existing)
    selected, small, too_small, twins, duplicates = [], [], [], [], 0
    for name, img in progress(frames, desc="import backgrounds", unit="img"):
        h = dhash(img)
        near = [k for k, other in kept.items() if bin(h ^ other).count("1") <= max_hamming]
        if near and (not photos or name in existing):
            duplicates += 1
            continue  # a near-duplicate video frame, or a photo imported before
        if photos and min(img.shape[:2]) < MIN_SHORT_SIDE:
            too_small.append(f"{name} ({img.shape[1]}x{img.shape[0]})")
            continue
        if near:
            twins.append(f"{name} ~ {near[0]}")
        if min(img.shape[:2]) < SMALL_SHORT_SIDE:
            small.append(f"{name} ({img.shape[1]}x{img.shape[0]})")
        kept[name] = h
        selected.append((name, _resize_short_side(img, short_side)))
        if limit is not None and len(selected) >= limit:
            break
    if too_small:
        warn(f"refused {len(too_small)} photo(s) with a shorter side under {MIN_SHORT_SIDE} px, too small for a "
             f"background: {listing(too_small)}")
    if small:
        warn(f"{len(small)} background(s) have a shorter side under {SMALL_SHORT_SIDE} px and will be upscaled "
             f"(at most {MAX_UPSCALE:g}x, cropped less) in renders of 640x480 or larger, looking softer than the "
             f"objects: {listing(small)}; larger photos of your table are better")
    if twins:
        warn(f"kept {len(twins)} near-duplicate photo(s) ({listing(twins)}): renders keep near-duplicates in "
             "one split, so they add variety to that split only")
    if not selected:
        why = [f"{len(skipped)} unusable (first {skipped[0][0].name}: {skipped[0][1]})"] if skipped else []
        if too_small:
            why.append(f"{len(too_small)} too small")
        if duplicates:
            what = "already imported into" if photos else "near-duplicates of images already kept or in"
            why.append(f"{duplicates} {what} {out} (near-duplicates within --max-hamming {max_hamming} bits; "
                       "lower --max-hamming to keep more)")
        raise UserError(f"no new backgrounds in {source}: {'; '.join(why) or 'the video holds no frames'}")
    _skipped(f"photos in {source}", skipped)
    with atomic.all_or_nothing(out) as written:
        for name, img in selected:
            path = out / f"{name}.jpg"
            atomic.write_bytes(path, encode_jpeg(img))
            written.append(path)
    return written


def encode_jpeg(img: np.ndarray, quality: int = 92, drawn: bool = False) -> bytes:
    """``img`` (BGR) as JPEG bytes; ``drawn`` puts :data:`DRAWN_MARK` in a comment segment after the JFIF header,
    so the file says it is synthgen's own drawing wherever it is copied (see :func:`table_top_share`)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok, "OpenCV failed to encode a JPEG"
    data = buf.tobytes()
    if drawn:
        assert data[:4] == b"\xff\xd8\xff\xe0", "OpenCV's JPEG starts with SOI and a JFIF segment"
        header_end = 4 + int.from_bytes(data[4:6], "big")
        data = data[:header_end] + _DRAWN_SEGMENT + data[header_end:]
    return data


def is_drawn(path: Path) -> bool:
    """Whether ``path`` is a background synthgen drew (a demo table top, a simulated cell view)."""
    with open(path, "rb") as f:
        head = f.read(HEADER_BYTES)
    return _DRAWN_SEGMENT in head


def table_top_share(folder: Path) -> float:
    """``render --procedural-backgrounds``' default for the backgrounds in ``folder``: 0.5 when it holds photos
    (real photos of unseen scenes scored higher, bench/MODES.md), 0 when synthgen drew every one of them
    (demo table tops already are procedural, and half more lost on held-out demo images; a simulated cell's
    views are the robot's own scene)."""
    files = image_files(folder) if Path(folder).is_dir() else []
    return 0.0 if files and all(is_drawn(p) for p in files) else PHOTO_TABLE_TOP_SHARE


# --------------------------------------------------------------------------------------------------
# Using backgrounds at render time


@dataclass(frozen=True)
class BackgroundSet:
    """The usable background images of a folder, in name order (the order image seeds index), with
    their dHashes (near-duplicates are split together) and sizes (width, height)."""

    paths: tuple[Path, ...]
    hashes: tuple[int, ...] = ()
    sizes: tuple[tuple[int, int], ...] = ()

    @classmethod
    def scan(cls, folder: Path) -> "BackgroundSet":
        """List and test-decode every image of ``folder``; corrupt, truncated and tiny (under ``MIN_SIDE``)
        ones are skipped with one warning.

        Raises :class:`UserError` when the folder is missing or holds no usable image.
        """
        folder = Path(folder)
        if not folder.is_dir():
            raise UserError(f"backgrounds folder {folder} does not exist: create it with "
                            f"'synthgen backgrounds demo --out {folder}' or 'synthgen backgrounds import PATH'")
        usable, skipped, hashes, sizes = [], [], [], []
        for p in image_files(folder):
            thumb, why = _usable(p, cv2.IMREAD_REDUCED_GRAYSCALE_4)
            if thumb is None:
                skipped.append((p, why))
                continue
            usable.append(p)
            hashes.append(dhash(thumb))
            with Image.open(p) as image:
                sizes.append(image.size)
        if not usable:
            found = f" ({len(skipped)} unusable, first {skipped[0][0].name}: {skipped[0][1]})" if skipped else ""
            raise UserError(f"no usable background images in {folder}{found}: add photos with "
                            f"'synthgen backgrounds import PATH' or run 'synthgen backgrounds demo --out {folder}'")
        _skipped(f"backgrounds in {folder}", skipped)
        return cls(tuple(usable), tuple(hashes), tuple(sizes))

    def __add__(self, other: "BackgroundSet") -> "BackgroundSet":
        """The images of both sets, ``self``'s first (so ``self``'s indices stay valid)."""
        return BackgroundSet(self.paths + other.paths, self.hashes + other.hashes, self.sizes + other.sizes)

    def groups(self) -> list[list[int]]:
        """The images in groups of near-duplicates (dHash within :data:`DUPLICATE_BITS`, transitively),
        each group in name order, groups by their first image."""
        parent = list(range(len(self.paths)))

        def root(i: int) -> int:
            while parent[i] != i:
                i = parent[i]
            return i

        for i in range(len(self.paths)):
            for j in range(i):
                if bin(self.hashes[i] ^ self.hashes[j]).count("1") <= DUPLICATE_BITS:
                    parent[root(i)] = root(j)
        groups: dict[int, list[int]] = {}
        for i in range(len(self.paths)):
            groups.setdefault(root(i), []).append(i)
        return sorted(groups.values())

    def split(self, images: dict[str, int], seed: int) -> dict[str, tuple[int, ...]]:
        """Background indices of each split, disjoint: the groups of near-duplicates, shuffled by
        ``default_rng([seed, 0xB6])``, one to each split with images, the rest shared out in proportion
        to the splits' image counts (largest remainder). UserError when there are fewer groups than
        splits with images."""
        needed = [name for name, n in images.items() if n > 0]
        groups = self.groups()
        if len(groups) < len(needed):
            folder = self.paths[0].parent
            raise UserError(
                f"backgrounds folder {folder} holds {len(groups)} distinct background(s) ({len(self.paths)} "
                f"images; near-duplicates count once) for {len(needed)} splits with images ({', '.join(needed)}): "
                f"no split may show another's backgrounds, so at least {len(needed)} are needed; add "
                f"{len(needed) - len(groups)} or more with 'synthgen backgrounds import PATH --out {folder}', or render "
                "fewer splits (e.g. --split 1:0:0)")
        order = np.random.default_rng([seed, 0xB6]).permutation(len(groups))
        spare, total = len(groups) - len(needed), sum(images[name] for name in needed)
        exact = {name: spare * images[name] / total for name in needed}
        counts = {name: 1 + int(exact[name]) for name in needed}
        for name in sorted(needed, key=lambda k: -(exact[k] - int(exact[k])))[:len(groups) - sum(counts.values())]:
            counts[name] += 1
        out, start = {}, 0
        for name in images:
            chosen = order[start:start + counts.get(name, 0)]
            start += len(chosen)
            out[name] = tuple(sorted(i for g in chosen for i in groups[g]))
        return out

    def smaller_than(self, size: tuple[int, int]) -> list[str]:
        """The images too small to cover ``size`` = (width, height) without upscaling, as ``NAME (WxH)``."""
        width, height = size
        return [f"{p.name} ({w}x{h})" for p, (w, h) in zip(self.paths, self.sizes) if w < width or h < height]

    def digests(self) -> dict[str, str]:
        """File name -> hash of its bytes, for every usable background (what a resumed render must still find)."""
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in self.paths}

    def load(self, index: int) -> np.ndarray:
        """Background ``index`` as BGR uint8 (decoded once per process, then kept within
        :data:`~synthgen.memory.BACKGROUND_BUDGET_BYTES`)."""
        path = self.paths[index]
        return _DECODED.get(path, lambda: _decode(path))


_DECODED: BoundedCache[Path, np.ndarray] = BoundedCache(BACKGROUND_BUDGET_BYTES, lambda image: image.nbytes)


def _decode(path: Path) -> np.ndarray:
    try:
        img = read_picture(path)
    except PictureError as exc:
        raise UserError(f"background {path} became unusable during the run ({exc}); restore it and re-run "
                        "the same command to resume") from None
    img.setflags(write=False)
    return img


def sample_background(backgrounds: BackgroundSet, size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random view (:func:`background_view`) of a random background at ``size`` = (width, height)."""
    return background_view(backgrounds.load(int(rng.integers(len(backgrounds.paths)))), size, rng)


def background_view(src: np.ndarray, size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random view of ``src`` at ``size`` = (width, height): crop, zoom and flips.

    The crop keeps the output's aspect ratio and spans 40-100 % of the largest such crop (less of the
    range for a photo smaller than the output: never magnified beyond :data:`MAX_UPSCALE`), so one photo
    is seen at several scales. (Backgrounds carry no labels, so whole-pixel crops are exact enough.)
    """
    width, height = size
    sh, sw = src.shape[:2]
    largest = min(sw / width, sh / height)
    scale = largest * float(rng.uniform(min(1.0, max(0.4, 1.0 / (MAX_UPSCALE * largest))), 1.0))
    cw, ch = max(1, round(width * scale)), max(1, round(height * scale))
    x0, y0 = int(rng.integers(sw - cw + 1)), int(rng.integers(sh - ch + 1))
    crop = src[y0:y0 + ch, x0:x0 + cw]
    flip = int(rng.integers(4))                              # none, vertical, horizontal, both
    if flip:
        crop = cv2.flip(crop, {1: 0, 2: 1, 3: -1}[flip])
    # Bilinear even when shrinking: crops shrink by at most 1/0.4 on imported (<= 720 px) photos, and the
    # area filter would cost more than the rest of an image's compositing.
    return cv2.resize(crop, (width, height), interpolation=cv2.INTER_LINEAR)
