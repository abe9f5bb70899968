"""Photometric augmentation of a finished composite: colour response, defocus, sensor noise, JPEG.

It acts on the whole image, objects and background alike, the way one camera would, and never moves a
pixel, so labels are untouched. ``--no-augment`` skips it (and writes JPEGs at a fixed quality).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

FIXED_JPEG_QUALITY = 95
NOISE_TILE_SIGMA = 32.0  # the tile's noise, stored as uint8 around 128


@lru_cache(maxsize=4)
def _noise_tile(height: int, width: int) -> np.ndarray:
    """A fixed field of Gaussian noise twice the image size (a constant, seeded once: not global state).

    Each image reads a random window of it at a random strength: as good as fresh noise for a detector,
    at the cost of one saturating add instead of drawing a million normal deviates per image.
    """
    noise = np.random.default_rng(0x5EED).normal(128.0, NOISE_TILE_SIGMA, (2 * height, 2 * width, 3))
    tile = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
    tile.setflags(write=False)
    return tile


def colour_lut(rng: np.random.Generator) -> np.ndarray:
    """A per-channel 256-entry table: white-balance gain, contrast about mid-grey, brightness, gamma."""
    x = np.arange(256, dtype=np.float64)[:, None] / 255.0
    gain = rng.uniform(0.9, 1.1, 3)
    contrast = rng.uniform(0.8, 1.2)
    brightness = rng.uniform(-0.08, 0.08)
    gamma = np.exp(rng.uniform(np.log(0.8), np.log(1.25)))
    y = np.clip((x * gain - 0.5) * contrast + 0.5 + brightness, 0.0, 1.0) ** gamma
    return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8).reshape(256, 1, 3)


def photometric(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour jitter, an occasional slight defocus blur and Gaussian noise of sigma 0..6 grey levels."""
    out = cv2.LUT(image, colour_lut(rng))
    if rng.random() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), float(rng.uniform(0.3, 1.0)))
    sigma = float(rng.uniform(0.0, 6.0))
    h, w = out.shape[:2]
    tile = _noise_tile(h, w)
    y0, x0 = int(rng.integers(h + 1)), int(rng.integers(w + 1))
    noise = tile[y0:y0 + h, x0:x0 + w]
    k = sigma / NOISE_TILE_SIGMA
    return cv2.addWeighted(out, 1.0, noise, k, -128.0 * k)


def encode(image: np.ndarray, image_format: str, augment: bool, rng: np.random.Generator) -> bytes:
    """The image file's bytes. With augmentation JPEG quality is drawn in 60..95 (a PNG gets one JPEG
    round trip at such a quality half of the time), so compression artefacts vary as in real captures."""
    if image_format == "jpg":
        quality = int(rng.integers(60, 96)) if augment else FIXED_JPEG_QUALITY
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    else:
        if augment and rng.random() < 0.5:
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(60, 96))])
            image = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    assert ok, f"OpenCV failed to encode a {image_format} image"
    return buf.tobytes()
