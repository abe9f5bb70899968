"""Material jitter: hue rotation of an object's colours, gloss, and procedural textures for meshes whose
scan lost its texture -- so a detector trained on renders does not learn one can's exact paint."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import trimesh

from synthgen.scene import Appearance

#: ``--appearance fixed``: the mesh as scanned.
FIXED_APPEARANCE = Appearance()
#: Share of an object's renders that ``--realism textures`` paints with a procedural texture. Faithful
#: textures alone taught a detector nine packages, not tops: trained on nine textured YCB scans it found 0 of
#: 220 real tops, against 48 for the 14 procedural demo objects (issue 13's A/B, same recipe and budget).
RETEXTURE_SHARE = 0.5


def sample_appearance(rng: np.random.Generator, hue: float = math.radians(30.0), coated: bool = False,
                      dented: bool = False, retextured: bool = False) -> Appearance:
    """Random jitter: hue rotated by up to ``hue`` radians either way, gloss uniform in [0, 1], and a
    seed for the procedural texture used when a mesh's texture is missing. ``coated``: half the time
    the labelled faces are glossy on their own (face gloss 0.6-1: a lid, a laminated carton);
    ``dented``: half the time a box's upward face sags 0.5-4 mm and its long sides bow in by up to 5 %;
    ``retextured``: half the time the mesh's own texture gives way to the procedural one."""
    appearance = Appearance(hue_shift=float(rng.uniform(-hue, hue)), gloss=float(rng.uniform(0.0, 1.0)),
                            texture_seed=int(rng.integers(0, 2**31 - 1)))
    if coated and rng.random() < 0.5:
        appearance = dataclasses.replace(appearance, face_gloss=float(rng.uniform(0.6, 1.0)))
    if dented and rng.random() < 0.5:
        appearance = dataclasses.replace(appearance, sag_m=float(rng.uniform(0.0005, 0.004)),
                                         squeeze=float(rng.uniform(0.0, 0.05)))
    if retextured and rng.random() < RETEXTURE_SHARE:
        appearance = dataclasses.replace(appearance, retextured=True)
    return appearance


def rotate_hue(rgb: np.ndarray, angle: float) -> np.ndarray:
    """Rotate the hue of uint8 RGB(A) colours (any leading shape) by ``angle`` radians; alpha is kept."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    if angle == 0.0:
        return rgb.copy()
    flat = np.ascontiguousarray(rgb.reshape(-1, 1, rgb.shape[-1])[:, :, :3])
    hsv = cv2.cvtColor(flat, cv2.COLOR_RGB2HSV_FULL)  # hue in 0..255 for the full turn
    shift = int(round(angle / (2 * math.pi) * 256.0))
    hsv[:, :, 0] = ((hsv[:, :, 0].astype(np.int32) + shift) % 256).astype(np.uint8)
    out = rgb.reshape(-1, 1, rgb.shape[-1]).copy()
    out[:, :, :3] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB_FULL)
    return out.reshape(rgb.shape)


def procedural_colours(points: np.ndarray, seed: int) -> np.ndarray:
    """RGBA uint8 colours of a random smooth pattern at ``points`` (mesh frame, metres).

    A few random plane waves (bands along the axis, like a label, plus blotches) mapped through a random
    two- or three-colour palette: cheap, seeded, and seam-free because it needs no UVs.
    """
    rng = np.random.default_rng([seed, 0x7E57])
    size = float(np.ptp(points, axis=0).max()) or 1.0
    field = np.zeros(len(points))
    for k in range(int(rng.integers(2, 5))):
        direction = rng.normal(size=3)
        if k == 0:
            direction = np.array([0.0, 0.0, 1.0])  # bands around the primitive axis
        direction /= np.linalg.norm(direction)
        frequency = 2 * math.pi / (size * rng.uniform(0.15, 0.8))
        field += rng.uniform(0.3, 1.0) * np.sin(frequency * points @ direction + rng.uniform(0, 2 * math.pi))
    t = 1.0 / (1.0 + np.exp(-3.0 * field / (np.abs(field).max() + 1e-12) * rng.uniform(1.0, 4.0)))
    palette = rng.uniform(0.0, 255.0, size=(int(rng.integers(2, 4)), 3))
    position = t * (len(palette) - 1)
    lower = np.minimum(position.astype(int), len(palette) - 2)
    frac = (position - lower)[:, None]
    rgb = palette[lower] * (1 - frac) + palette[lower + 1] * frac
    return np.column_stack([np.round(rgb), np.full(len(points), 255.0)]).astype(np.uint8)


def procedural_texture_seed(appearance: Appearance, texture: str) -> int | None:
    """The procedural texture an object is drawn with: its ``texture_seed`` when its mesh's texture is
    missing or the appearance is ``retextured``, else None (the mesh's own colours)."""
    return appearance.texture_seed if texture == "missing" or appearance.retextured else None


def styled_mesh(mesh: trimesh.Trimesh, texture_seed: int | None) -> trimesh.Trimesh:
    """``mesh`` as the renderer uploads it: given a ``texture_seed`` (:func:`procedural_texture_seed`),
    procedural vertex colours on a copy subdivided finely enough (edges <= 1/24 of its size) to carry the
    pattern; else ``mesh`` itself (hue and gloss are applied at draw time). The renderer keeps the
    subdivided geometry per asset and repaints it for each seed (``renderer._Paintable``)."""
    if texture_seed is None:
        return mesh
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces,
                                                       max_edge=float(np.ptp(mesh.vertices, axis=0).max()) / 24.0)
    out = trimesh.Trimesh(vertices, faces, process=False)
    out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=procedural_colours(vertices, texture_seed))
    return out
