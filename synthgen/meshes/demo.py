"""The project's own scan-like mesh library: procedural cans, cups, tubes, buckets, boxes and a ball.

Each object of :data:`DEMO_OBJECTS` is built as a scan would arrive: a surface with slightly
rounded edges, mild smooth surface noise, a procedural label texture (UV-mapped image drawn with
OpenCV; the ball has vertex colours instead), in millimetres, in a random orientation and position.
It is written to a file (OBJ + MTL + PNG, GLB, PLY or STL) and imported through the same
:func:`synthgen.meshes.library.add` as a real scan, so loading, unit guessing, fitting and
canonicalisation run on every build. The catalogue sizes are the generating parameters a fit
must recover.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

from synthgen.errors import UserError
from synthgen.meshes.library import DEFAULT_LIBRARY, LibraryEntry, add, load_library
from synthgen.progress import progress

NOISE_MM = 0.25  # amplitude of the smooth surface noise
STEP_MM = 4.0  # mesh resolution along flat directions


@dataclass(frozen=True)
class DemoObject:
    """One demo object: its generating size in mm (cylinder ``(diameter, height)``; box ``(x, y, z)``
    with ``x >= y`` and ``z`` the shortest edge; sphere ``(diameter,)``), label and source format."""

    name: str
    kind: str
    size_mm: tuple[float, ...]
    label: str
    colours: tuple[tuple[int, int, int], tuple[int, int, int]]  # RGB: background, accent
    edge_mm: float
    file_format: str


DEMO_OBJECTS: tuple[DemoObject, ...] = (
    DemoObject("soup_can", "cylinder", (67.0, 101.0), "TOMATO SOUP", ((200, 30, 35), (245, 240, 225)), 1.5, "obj"),
    DemoObject("tuna_can", "cylinder", (85.0, 38.0), "TUNA", ((30, 90, 170), (250, 200, 40)), 1.5, "glb"),
    DemoObject("coffee_cup", "cylinder", (80.0, 110.0), "CAFE", ((245, 245, 240), (120, 70, 40)), 3.0, "obj"),
    DemoObject("chip_tube", "cylinder", (75.0, 250.0), "CRISPS", ((240, 170, 20), (180, 20, 30)), 2.0, "glb"),
    DemoObject("paint_bucket", "cylinder", (220.0, 200.0), "PAINT", ((235, 235, 235), (40, 120, 60)), 3.0, "stl"),
    DemoObject("energy_drink", "cylinder", (53.0, 135.0), "VOLT", ((20, 20, 25), (90, 220, 60)), 1.5, "obj"),
    DemoObject("candle_jar", "cylinder", (90.0, 95.0), "LAVENDER", ((160, 130, 200), (250, 250, 250)), 3.0, "glb"),
    DemoObject("milk_carton", "box", (170.0, 96.0, 64.0), "MILK", ((245, 248, 252), (40, 110, 200)), 2.0, "obj"),
    DemoObject("biscuit_box", "box", (200.0, 75.0, 50.0), "BISCUITS", ((150, 60, 30), (250, 215, 120)), 2.0, "glb"),
    DemoObject("coffee_box", "box", (160.0, 100.0, 85.0), "ESPRESSO", ((60, 35, 25), (215, 170, 90)), 2.0, "obj"),
    DemoObject("pie_box", "box", (230.0, 230.0, 50.0), "APPLE PIE", ((250, 235, 200), (170, 40, 40)), 2.5, "glb"),
    DemoObject("tea_box", "box", (150.0, 75.0, 65.0), "GREEN TEA", ((40, 140, 80), (240, 240, 230)), 2.0, "obj"),
    DemoObject("cereal_box", "box", (280.0, 195.0, 70.0), "CORN FLAKES", ((250, 250, 245), (230, 50, 40)), 2.0, "glb"),
    DemoObject("ball", "sphere", (68.0,), "BALL", ((210, 230, 50), (250, 250, 250)), 0.0, "ply"),
    # Appended (object i is drawn from rng [seed, i]: the others stay byte-identical): with the pie box too
    # wide for the gripper across either side, this makes the sixth box the grasp protocol can take.
    DemoObject("sugar_box", "box", (140.0, 90.0, 45.0), "SUGAR", ((245, 245, 250), (30, 70, 160)), 2.0, "obj"),
)


# --- surfaces (mm, centred on the primitive's canonical frame) ---

def _smooth_noise(points: np.ndarray, rng: np.random.Generator, amplitude: float) -> np.ndarray:
    """A smooth random field over space (a few plane waves of 6-30 mm wavelength), RMS ``amplitude``."""
    k = 8
    directions = rng.normal(size=(k, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    waves = directions * (2 * np.pi / rng.uniform(6.0, 30.0, size=(k, 1)))
    phases = rng.uniform(0, 2 * np.pi, size=k)
    return amplitude * np.sqrt(2.0 / k) * np.sin(points @ waves.T + phases).sum(axis=1)


def _grid_faces(rows: int, cols: int, flip: bool = False) -> np.ndarray:
    """Two triangles per cell of a ``rows x cols`` vertex grid (row-major), counter-clockwise."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a, b = i * cols + j, i * cols + j + 1
    c, d = (i + 1) * cols + j + 1, (i + 1) * cols + j
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return tris[:, ::-1] if flip else tris


def _cylinder_surface(radius: float, height: float, fillet: float):
    """A closed cylinder with filleted rims as a surface of revolution: vertices, faces, normals, UVs.

    ``v`` runs along the profile (bottom centre -> rim -> side -> rim -> top centre) by arc length,
    ``u`` around the axis; the texture's bands follow from the returned profile breakpoints.
    """
    arc = np.linspace(-np.pi / 2, 0, 7)
    bottom = np.stack([np.linspace(0, radius - fillet, max(3, int((radius - fillet) / STEP_MM)), endpoint=False),
                       np.zeros(max(3, int((radius - fillet) / STEP_MM)))], 1)
    rim_low = np.stack([radius - fillet + fillet * np.cos(arc), fillet + fillet * np.sin(arc)], 1)
    n_side = max(3, int((height - 2 * fillet) / STEP_MM))
    side = np.stack([np.full(n_side, radius), np.linspace(fillet, height - fillet, n_side)], 1)[1:-1]
    rim_high = np.stack([rim_low[::-1, 0], height - rim_low[::-1, 1]], 1)
    top = np.stack([bottom[::-1, 0], np.full(len(bottom), height)], 1)
    profile = np.concatenate([bottom, rim_low, side, rim_high, top])
    length = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(profile, axis=0), axis=1))])
    tangent = np.gradient(profile, axis=0)
    normal_2d = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
    normal_2d /= np.linalg.norm(normal_2d, axis=1, keepdims=True)
    n_theta = 80
    theta = np.linspace(0, 2 * np.pi, n_theta + 1)
    c, s = np.cos(theta)[None, :], np.sin(theta)[None, :]
    rho, z = profile[:, :1], profile[:, 1:]
    vertices = np.stack([rho * c, rho * s, np.broadcast_to(z, rho.shape[:1] + theta.shape)], -1).reshape(-1, 3)
    normals = np.stack([normal_2d[:, :1] * c, normal_2d[:, :1] * s,
                        np.broadcast_to(normal_2d[:, 1:], (len(profile), len(theta)))], -1).reshape(-1, 3)
    uv = np.stack(np.meshgrid(theta / (2 * np.pi), length / length[-1], indexing="xy"), -1).reshape(-1, 2)
    faces = _grid_faces(len(profile), len(theta))
    side_start = len(bottom) + len(rim_low) - 1
    side_band = (length[side_start] / length[-1], length[side_start + len(side) + 1] / length[-1])
    return vertices, faces, normals, uv, side_band, length[-1]


def _rounded_box_surface(extents: np.ndarray, fillet: float):
    """A box with rounded edges: six face grids (own UV cell each) mapped onto the rounded surface.

    Cells of the 3 x 2 texture atlas, in order: +z, -z, +x, -x, +y, -y.
    """
    half = extents / 2

    def axis_grid(h: float) -> np.ndarray:
        inner = np.linspace(-h + fillet, h - fillet, max(3, int(2 * (h - fillet) / STEP_MM)))
        edge = np.linspace(0, fillet, 5)[1:]
        return np.concatenate([(-h + fillet - edge)[::-1], inner, h - fillet + edge])

    grids = [axis_grid(h) for h in half]
    vertices, faces, normals, uv = [], [], [], []
    for cell, (axis, sign) in enumerate(((2, 1), (2, -1), (0, 1), (0, -1), (1, 1), (1, -1))):
        ua, va = (axis + 1) % 3, (axis + 2) % 3
        gu, gv = np.meshgrid(grids[ua], grids[va], indexing="ij")
        q = np.zeros(gu.shape + (3,))
        q[..., axis], q[..., ua], q[..., va] = sign * half[axis], gu, gv
        q = q.reshape(-1, 3)
        inner = np.clip(q, -(half - fillet), half - fillet)
        direction = (q - inner) / np.linalg.norm(q - inner, axis=1, keepdims=True)
        col, row = cell % 3, cell // 3
        s = (gu.ravel() + half[ua]) / extents[ua]
        t = (gv.ravel() + half[va]) / extents[va]
        faces.append(_grid_faces(*gu.shape, flip=sign > 0) + sum(len(v) for v in vertices))
        vertices.append(inner + fillet * direction)
        normals.append(direction)
        uv.append(np.stack([(col + 0.02 + 0.96 * s) / 3, (row + 0.02 + 0.96 * t) / 2], 1))
    return np.concatenate(vertices), np.concatenate(faces), np.concatenate(normals), np.concatenate(uv)


# --- label textures (RGB images; uv (0, 0) is the image's bottom-left) ---

def _fit_text(canvas: np.ndarray, text: str, box: tuple[int, int, int, int], colour, thickness_frac=0.08) -> None:
    """Draw ``text`` as large as fits the pixel rectangle ``(x0, y0, x1, y1)``, centred."""
    x0, y0, x1, y1 = box
    font = cv2.FONT_HERSHEY_DUPLEX
    (w, h), _ = cv2.getTextSize(text, font, 1.0, 2)
    scale = 0.9 * min((x1 - x0) / w, (y1 - y0) / h)
    thickness = max(1, int(scale * h * thickness_frac))
    (w, h), base = cv2.getTextSize(text, font, scale, thickness)
    org = (int((x0 + x1 - w) / 2), int((y0 + y1 + h) / 2))
    cv2.putText(canvas, text, org, font, scale, colour, thickness, cv2.LINE_AA)


def _barcode(canvas: np.ndarray, box: tuple[int, int, int, int], rng: np.random.Generator) -> None:
    x0, y0, x1, y1 = box
    cv2.rectangle(canvas, (x0, y0), (x1, y1), (255, 255, 255), -1)
    x = x0 + 3
    while x < x1 - 6:
        w = int(rng.integers(1, 4))
        cv2.rectangle(canvas, (x, y0 + 3), (x + w - 1, y1 - 3), (0, 0, 0), -1)
        x += w + int(rng.integers(1, 4))


def _panel(width: int, height: int, obj: DemoObject, rng: np.random.Generator, role: str) -> np.ndarray:
    """One printed panel: background, accent band, stripes, the product name, and a barcode on backs."""
    bg, accent = obj.colours
    img = np.full((height, width, 3), bg, dtype=np.uint8)
    band_y = int(height * rng.uniform(0.3, 0.45))
    band_h = int(height * rng.uniform(0.25, 0.35))
    if role in ("front", "label"):
        cv2.rectangle(img, (0, band_y), (width, band_y + band_h), accent, -1)
        repeats = 2 if role == "label" else 1
        for k in range(repeats):
            _fit_text(img, obj.label, (k * width // repeats, band_y, (k + 1) * width // repeats, band_y + band_h), bg)
        for y in (int(height * 0.08), int(height * 0.92)):
            cv2.line(img, (0, y), (width, y), accent, max(2, height // 60))
        if role == "label":
            bw, bh = max(20, width // 10), max(12, height // 6)
            bx, by = int(width * rng.uniform(0.05, 0.15)), int(height * 0.7)
            _barcode(img, (bx, by, bx + bw, min(height - 2, by + bh)), rng)
    elif role == "back":
        for k in range(int(rng.integers(5, 9))):
            y = int(height * (0.15 + 0.08 * k))
            cv2.line(img, (int(width * 0.1), y), (int(width * rng.uniform(0.5, 0.9)), y), accent, max(2, height // 50))
        _barcode(img, (int(width * 0.6), int(height * 0.7), int(width * 0.9), int(height * 0.9)), rng)
    else:  # a side or end: stripes and the name small
        for k in range(3):
            x = int(width * (0.2 + 0.3 * k))
            cv2.line(img, (x, 0), (x, height), accent, max(2, width // 40))
        _fit_text(img, obj.label, (0, int(height * 0.4), width, int(height * 0.6)), accent)
    return img


def _cylinder_texture(obj: DemoObject, side_band: tuple[float, float], profile_mm: float,
                      rng: np.random.Generator) -> np.ndarray:
    """A label around the side and brushed-metal lids, at equal pixel pitch around and along."""
    radius = obj.size_mm[0] / 2
    width = 1024
    px_per_mm = width / (2 * np.pi * radius)
    height = int(np.clip(profile_mm * px_per_mm, 256, 2048)) // 8 * 8
    img = np.full((height, width, 3), 175, dtype=np.uint8)
    for y in range(0, height, 6):
        cv2.line(img, (0, y), (width, y), (150, 150, 155), 1)
    y_top, y_bottom = int((1 - side_band[1]) * height), int((1 - side_band[0]) * height)
    img[y_top:y_bottom] = _panel(width, y_bottom - y_top, obj, rng, "label")
    return img


def _box_texture(obj: DemoObject, rng: np.random.Generator, cell_px: int = 512) -> np.ndarray:
    """A 3 x 2 atlas of printed panels, each drawn at the face's aspect then resized into its cell."""
    extents = np.asarray(obj.size_mm)
    atlas = np.zeros((2 * cell_px, 3 * cell_px, 3), dtype=np.uint8)
    roles = ("front", "back", "side", "side", "side", "side")
    for cell, axis in enumerate((2, 2, 0, 0, 1, 1)):
        ua, va = (axis + 1) % 3, (axis + 2) % 3
        ppm = cell_px / max(extents[ua], extents[va])
        w, h = max(32, int(extents[ua] * ppm)), max(32, int(extents[va] * ppm))
        panel = _panel(w, h, obj, rng, roles[cell])
        # Panel x runs along the face's u axis, panel rows downward along -v (image convention).
        col, row = cell % 3, cell // 3
        y0 = (1 - row) * cell_px
        atlas[y0:y0 + cell_px, col * cell_px:(col + 1) * cell_px] = cv2.resize(panel, (cell_px, cell_px))
    return atlas


# --- scan-like meshes ---

def scan_like_mesh(obj: DemoObject, rng: np.random.Generator) -> trimesh.Trimesh:
    """``obj`` as a scan: rounded, noisy, textured, in mm, in a random pose. Deterministic given ``rng``."""
    mesh = textured_mesh(obj, rng, NOISE_MM)
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    pose[:3, 3] = rng.uniform(-100, 100, size=3)
    mesh.apply_transform(pose)
    return mesh


def textured_mesh(obj: DemoObject, rng: np.random.Generator, noise_mm: float) -> trimesh.Trimesh:
    """``obj`` rounded and textured, its surface moved by smooth noise of RMS ``noise_mm`` (none at 0), in mm,
    centred on its primitive's centre with the primitive's axes (a box's ``size_mm`` along x, y, z)."""
    if obj.kind == "cylinder":
        diameter, height = obj.size_mm
        vertices, faces, normals, uv, band, profile = _cylinder_surface(diameter / 2, height, obj.edge_mm)
        vertices = vertices - [0, 0, height / 2]
        image = _cylinder_texture(obj, band, profile, rng)
    elif obj.kind == "box":
        vertices, faces, normals, uv = _rounded_box_surface(np.asarray(obj.size_mm), obj.edge_mm)
        image = _box_texture(obj, rng)
    else:
        sphere = trimesh.creation.icosphere(subdivisions=4, radius=obj.size_mm[0] / 2)
        vertices, faces, normals, uv, image = sphere.vertices, sphere.faces, sphere.vertex_normals, None, None
    if noise_mm > 0:
        vertices = vertices + normals * _smooth_noise(vertices, rng, noise_mm)[:, None]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.update_faces(mesh.nondegenerate_faces())
    if image is not None:
        # A white diffuse factor: trimesh's default (0.4 grey) would darken the label texture it multiplies.
        material = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(image), diffuse=[255, 255, 255, 255])
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    else:
        bg, accent = obj.colours  # a ball's curved seam band
        unit = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
        seam = np.abs(unit[:, 2] - 0.6 * np.sin(2 * np.arctan2(unit[:, 1], unit[:, 0]))) < 0.08
        colours = np.where(seam[:, None], accent, bg)
        rgba = np.column_stack([colours, np.full(len(seam), 255)])
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba)
    return mesh


def write_source(mesh: trimesh.Trimesh, folder: Path, name: str, file_format: str) -> Path:
    """Write ``mesh`` as ``folder/name.<format>`` (OBJ also writes its .mtl and texture image)."""
    path = folder / f"{name}.{file_format}"
    mesh.export(path)
    return path


def demo(library: str | Path = DEFAULT_LIBRARY, seed: int = 0, if_empty: bool = False,
         force: bool = False) -> list[LibraryEntry]:
    """Build the demo library into ``library`` (see the module docstring); return the entries built.

    ``if_empty`` skips the build (returning ``[]``) when ``library`` already holds objects; an existing
    demo name is an error unless ``force``. Object ``i`` is made from ``default_rng([seed, i])`` alone.
    """
    library = Path(library)
    if library.is_dir():
        existing = load_library(library)
        if if_empty and existing:
            return []
        clashes = sorted({e.name for e in existing} & {o.name for o in DEMO_OBJECTS})
        if clashes and not force:
            raise UserError(f"{library} already holds {', '.join(clashes)}; pass --force to rebuild the demo objects")
    built = []
    with tempfile.TemporaryDirectory(prefix="synthgen-demo-") as tmp:
        for i, obj in enumerate(progress(DEMO_OBJECTS, total=len(DEMO_OBJECTS), desc="demo meshes", unit="mesh")):
            mesh = scan_like_mesh(obj, np.random.default_rng([seed, i]))
            folder = Path(tmp) / obj.name
            folder.mkdir()
            path = write_source(mesh, folder, obj.name, obj.file_format)
            source = f"synthgen meshes demo --seed {seed} ({path.name}, mm, random pose)"
            built.append(add(path, name=obj.name, library=library, force=True, source=source))
    return built
