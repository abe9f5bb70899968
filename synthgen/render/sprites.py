"""Sprites: one object rendered from one viewpoint, cut to its alpha box, with its labels in sprite pixels.

An object rests on the table (world z = 0) in one of its stable poses, centred on the origin; the
camera looks at the centre of its primitive from the viewpoint. Only the window of the camera's frame
that holds the object is rendered (a principal-point shift, :meth:`Camera.window`), so the sprite's
pixels are exactly those of the full frame at ``crop_origin_px`` -- and an object larger than the
frame is never truncated.

:class:`SpriteCache` stores each sprite as one compressed file (:data:`SPRITE_MAGIC`) keyed by everything that decides its
pixels (object files, viewpoint, lighting, appearance, camera, stable pose, renderer settings), so
thousands of composites reuse a few hundred renders.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import lz4.block
import numpy as np

from synthgen.atomic import atomic_path
from synthgen.errors import UserError
from synthgen.geometry import transform_conic
from synthgen.meshes.library import load_library
from synthgen.meshes.primitive import Primitive
from synthgen.render.labels import FaceLabel, label_faces
from synthgen.memory import SPRITE_BUDGET_BYTES, BoundedCache, array_bytes
from synthgen.render.renderer import Z_NEAR, Renderer, RenderAsset, asset_cache, load_asset, shared_renderer
from synthgen.render.viewpoints import Viewpoint
from synthgen.scene import Appearance, Camera, Lighting, ObjectPose, Scene

__all__ = ["FaceLabel", "Sprite", "SpriteCache", "load_sprite", "render_sprite", "render_unlabelled_sprite",
           "resting_pose", "sample_stable_pose", "save_sprite", "sprite_renderer"]

#: Bump when a change to rendering or labelling alters sprite contents: old cache entries then miss.
SPRITE_FORMAT = 5  # 2: the fixed-size OSMesa buffer; 3: creases split by split_creases (patches, not facets);
# 4: hue turned on the rendered pixels, shading at pixel centres (sprite_renderer), directional-only mesh
# shader; 5: coated faces, dents
CANVAS_MARGIN_PX = 2


@dataclass(frozen=True, eq=False)
class Sprite:
    """One object's render cut to its alpha bounding box (+1 px), labels in sprite pixel coordinates."""

    object: str
    kind: str
    rgba: np.ndarray                 # (H, W, 4) uint8, straight alpha
    depth: np.ndarray                # (H, W) float32, metres along the optical axis, 0 where empty
    faces: tuple[FaceLabel, ...]     # upward, front-facing faces only
    distance_m: float                # camera-to-target distance of the render (scale reference)
    K: np.ndarray                    # (3, 3) intrinsics of the full frame it was cut from
    crop_origin_px: tuple[int, int]  # full-frame pixel of the sprite's pixel (0, 0)


def resting_pose(primitive: Primitive, stable_pose: int = 0) -> np.ndarray:
    """``T_world_obj`` of the object resting on the table in stable pose ``stable_pose``, centred on the origin."""
    poses = primitive.stable_poses
    if not 0 <= stable_pose < len(poses):
        raise UserError(f"object {primitive.name!r} has {len(poses)} stable pose(s); pose {stable_pose} does not exist")
    return np.asarray(poses[stable_pose]["T_rest_mesh"], dtype=np.float64)


def sample_stable_pose(primitive: Primitive, rng: np.random.Generator) -> int:
    """A stable pose index drawn with the poses' probabilities (how often a dropped object lands so)."""
    p = np.array([pose.get("probability", 0.0) for pose in primitive.stable_poses], dtype=float)
    if len(p) == 0:
        raise UserError(f"object {primitive.name!r} has no stable poses in its primitive.json; re-import it")
    p = p / p.sum() if p.sum() > 0 else np.full(len(p), 1.0 / len(p))
    return int(rng.choice(len(p), p=p))


def _target_world(primitive: Primitive, T_world_obj: np.ndarray) -> np.ndarray:
    """The centre of the primitive (mesh frame origin is the centre of its base), in the world."""
    centre_obj = np.array([0.0, 0.0, primitive.size_m[2] / 2.0, 1.0])
    return (T_world_obj @ centre_obj)[:3]


def _shift_label(label: FaceLabel, dx: int, dy: int, height: int, width: int) -> FaceLabel:
    """The label of a crop whose pixel (0, 0) is pixel (dx, dy) of the label's image."""
    rbox = label.rbox.copy()
    rbox[:2] -= (dx, dy)
    conic = None
    if label.conic is not None:
        conic = transform_conic(label.conic, np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy]]))
    return FaceLabel(label.name, label.shape, rbox, label.polygon_px - (dx, dy), conic,
                     label.visible[dy:dy + height, dx:dx + width].copy(), label.area_px)


def sprite_renderer(supersample: int = 3) -> Renderer:
    """The renderer of dataset sprites: coverage supersampled, each pixel shaded once at its centre, back
    faces of closed meshes culled (:class:`~synthgen.render.renderer.Renderer`; a sprite's camera is a
    pinhole outside the object). A third of the time of supersampled shading."""
    return shared_renderer(supersample, supersample_shading=False, cull_closed=True)


def render_sprite(asset: RenderAsset, primitive: Primitive, camera: Camera, viewpoint: Viewpoint,
                  lighting: Lighting, appearance: Appearance, stable_pose: int = 0,
                  renderer: Renderer | None = None) -> Sprite:
    """Render ``asset`` resting in ``stable_pose`` seen from ``viewpoint`` by ``camera`` (intrinsics; its
    pose is ignored) and cut the sprite out, labels included."""
    T_world_obj = resting_pose(primitive, stable_pose)
    return _render_cut(asset, primitive.kind, T_world_obj, _target_world(primitive, T_world_obj), camera, viewpoint,
                       lighting, appearance, renderer,
                       lambda window, depth: label_faces(primitive, T_world_obj, window, depth))


def render_unlabelled_sprite(asset: RenderAsset, camera: Camera, viewpoint: Viewpoint, lighting: Lighting,
                             appearance: Appearance, renderer: Renderer | None = None) -> Sprite:
    """The sprite of a mesh that carries no labels (a distractor), resting on the table as its mesh frame
    places it, seen from ``viewpoint`` at the centre of its bounds; kind ``"distractor"``, no faces."""
    target = asset.mesh.bounds.mean(axis=0)
    return _render_cut(asset, "distractor", np.eye(4), target, camera, viewpoint, lighting, appearance, renderer,
                       lambda window, depth: [])


def _render_cut(asset: RenderAsset, kind: str, T_world_obj: np.ndarray, target_world: np.ndarray, camera: Camera,
                viewpoint: Viewpoint, lighting: Lighting, appearance: Appearance, renderer: Renderer | None,
                labeller) -> Sprite:
    """Render the window of the frame looking at ``target_world`` that holds the object and cut it to
    its alpha box; ``labeller(window, depth)`` gives the window's face labels."""
    renderer = renderer or shared_renderer()
    frame = camera.posed(viewpoint.T_world_cam(target_world))

    # The window of the frame that holds the object: its projected vertices plus a margin.
    T_cam_obj = frame.T_cam_world @ T_world_obj
    pts_cam = asset.mesh.vertices @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    if pts_cam[:, 2].min() <= Z_NEAR:
        raise UserError(f"object {asset.name!r} reaches behind the camera at distance {viewpoint.distance:.3g} m; "
                        "raise the minimum --distance")
    uv = pts_cam[:, :2] / pts_cam[:, 2:3] * [frame.fx, frame.fy] + [frame.cx, frame.cy]
    x0, y0 = np.floor(uv.min(axis=0)).astype(int) - CANVAS_MARGIN_PX
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + CANVAS_MARGIN_PX + 1
    window = frame.window(int(x0), int(y0), int(x1 - x0), int(y1 - y0))

    scene = Scene(window, (ObjectPose(asset.name, T_world_obj, appearance),), lighting)
    render = renderer.render(scene, {asset.name: asset})
    labels = labeller(window, render.depth)

    rows = np.flatnonzero(render.rgba[..., 3].any(axis=1))
    cols = np.flatnonzero(render.rgba[..., 3].any(axis=0))
    if len(rows) == 0:
        raise UserError(f"object {asset.name!r} rendered empty from {viewpoint}; is its mesh degenerate?")
    top, left = max(rows[0] - 1, 0), max(cols[0] - 1, 0)
    bottom, right = min(rows[-1] + 2, window.height), min(cols[-1] + 2, window.width)
    h, w = bottom - top, right - left
    return Sprite(
        object=asset.name, kind=kind,
        rgba=render.rgba[top:bottom, left:right].copy(), depth=render.depth[top:bottom, left:right].copy(),
        faces=tuple(_shift_label(label, int(left), int(top), h, w) for label in labels),
        distance_m=float(viewpoint.distance), K=np.array(camera.K),
        crop_origin_px=(int(x0 + left), int(y0 + top)),
    )


# ----------------------------------------------------------------------------------------------- cache

def sprite_bytes(sprite: Sprite) -> int:
    """Bytes a sprite holds: pixels, depth and its faces' masks."""
    return array_bytes(sprite.rgba, sprite.depth, *(f.visible for f in sprite.faces))


def _sprite_arrays(sprite: Sprite) -> tuple[dict, dict[str, np.ndarray]]:
    """A sprite as its metadata (JSON-ready) and its arrays by name."""
    meta = {"object": sprite.object, "kind": sprite.kind, "distance_m": sprite.distance_m,
            "crop_origin_px": list(sprite.crop_origin_px),
            "faces": [{"name": f.name, "shape": f.shape, "area_px": f.area_px} for f in sprite.faces]}
    arrays = {"rgba": sprite.rgba, "depth": sprite.depth, "K": sprite.K}
    for i, f in enumerate(sprite.faces):
        arrays[f"face{i}_rbox"] = f.rbox
        arrays[f"face{i}_polygon_px"] = f.polygon_px
        arrays[f"face{i}_visible"] = f.visible
        if f.conic is not None:
            arrays[f"face{i}_conic"] = f.conic
    return meta, arrays


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _sprite_from_arrays(meta: dict, data: dict[str, np.ndarray]) -> Sprite:
    faces = tuple(
        FaceLabel(f["name"], f["shape"], _read_only(data[f"face{i}_rbox"]), _read_only(data[f"face{i}_polygon_px"]),
                  _read_only(data[f"face{i}_conic"]) if f"face{i}_conic" in data else None,
                  _read_only(data[f"face{i}_visible"]), float(f["area_px"]))
        for i, f in enumerate(meta["faces"]))
    return Sprite(meta["object"], meta["kind"], _read_only(data["rgba"]), _read_only(data["depth"]), faces,
                  float(meta["distance_m"]), _read_only(data["K"]), tuple(meta["crop_origin_px"]))


#: A sprite file: this line, the length of a JSON header (8 bytes, little-endian), the header (metadata and
#: each array's name, dtype and shape), then the arrays' bytes in that order, LZ4-compressed as one block.
#: (npz, a zip of one .npy per array, took a sixth of a warm worker's time to read back: a header parse and
#: an inflate per array, a dozen arrays a sprite. zlib at level 1, the format before, compressed 230 KB
#: sprites 2.8x in 3.6 ms and read them in 1.3 ms; LZ4 2.25x in 0.5 ms and 0.2 ms, measured once on 200
#: demo sprites.)
SPRITE_MAGIC = b"synthgen sprite lz4\n"


def save_sprite(sprite: Sprite, path: str | Path) -> None:
    """Write ``sprite`` to ``path`` atomically (format: :data:`SPRITE_MAGIC`)."""
    meta, arrays = _sprite_arrays(sprite)
    arrays = {name: np.ascontiguousarray(a) for name, a in arrays.items()}
    header = json.dumps({"meta": meta, "arrays": [[name, a.dtype.str, list(a.shape)] for name, a in arrays.items()]})
    body = lz4.block.compress(b"".join(a.tobytes() for a in arrays.values()))
    with atomic_path(path) as tmp:
        tmp.write_bytes(SPRITE_MAGIC + len(header).to_bytes(8, "little") + header.encode() + body)


def load_sprite(path: str | Path) -> Sprite:
    """Read a sprite written by :func:`save_sprite` (arrays read-only); ValueError when it is not one."""
    data = Path(path).read_bytes()
    if not data.startswith(SPRITE_MAGIC):
        raise ValueError(f"{path} is not a synthgen sprite")
    start = len(SPRITE_MAGIC) + 8
    end = start + int.from_bytes(data[len(SPRITE_MAGIC):start], "little")
    header = json.loads(data[start:end])
    body, arrays, offset = lz4.block.decompress(data[end:]), {}, 0
    for name, dtype, shape in header["arrays"]:
        a = np.frombuffer(body, dtype=dtype, count=math.prod(shape), offset=offset).reshape(shape)
        arrays[name], offset = a, offset + a.nbytes
    return _sprite_from_arrays(header["meta"], arrays)


class SpriteCache:
    """Sprites of a mesh library seen by one camera, rendered on a miss and stored under ``root``.

    ``get`` is deterministic: the same arguments give the same arrays whether rendered now or read
    back. Keys hash the object's mesh and primitive.json bytes, so editing the library invalidates its
    sprites. Recently used sprites are also kept in memory, up to ``memory_bytes``; render assets up to
    :data:`~synthgen.memory.ASSET_BUDGET_BYTES`. Meshes outside the library (distractors) are added with
    :meth:`add_unlabelled` and rendered without labels; generated labelled objects with :meth:`add_labelled`.
    """

    def __init__(self, root: str | Path, meshes_dir: str | Path, camera: Camera, supersample: int = 3,
                 memory_bytes: int = SPRITE_BUDGET_BYTES):
        self.root = Path(root)
        self.camera = camera
        self.supersample = supersample
        self.entries = {entry.name: entry for entry in load_library(meshes_dir)}
        self._assets = asset_cache()
        self._digests: dict[str, str] = {}
        self._unlabelled: dict[str, RenderAsset] = {}
        self._memory: BoundedCache[str, Sprite] = BoundedCache(memory_bytes, sprite_bytes)
        self.hits = self.misses = 0

    def add_unlabelled(self, asset: RenderAsset, digest: str) -> None:
        """Add a mesh that is not in the library (a distractor) under ``asset.name``: its sprites carry no
        labels and their keys hash ``digest`` (of the mesh's geometry or files) in place of library files."""
        if asset.name in self.entries:
            raise ValueError(f"{asset.name!r} is a library object")
        self._unlabelled[asset.name] = asset
        self._digests[asset.name] = digest

    def add_labelled(self, entry) -> None:
        """Add a labelled object that is not in the library (a
        :class:`~synthgen.meshes.procedural.ProceduralObject`): rendered and keyed as a library entry is."""
        if entry.name in self.entries or entry.name in self._unlabelled:
            raise ValueError(f"{entry.name!r} is already in the sprite cache")
        self.entries[entry.name] = entry

    def _entry(self, name: str):
        if name not in self.entries:
            raise UserError(f"object {name!r} is not in the mesh library "
                            f"(it has: {', '.join(sorted(self.entries)) or 'nothing'})")
        return self.entries[name]

    def _digest(self, name: str) -> str:
        """A hash of the object's render mesh and primitive.json bytes (read once)."""
        if name not in self._digests:
            self._digests[name] = self._entry(name).digest()
        return self._digests[name]

    def _asset(self, name: str) -> RenderAsset:
        """The object's render asset (loaded on a miss)."""
        return self._assets.get(name, lambda: load_asset(self._entry(name)))

    def key(self, object_name: str, viewpoint: Viewpoint, lighting: Lighting, appearance: Appearance,
            stable_pose: int = 0) -> str:
        """The cache key: a hash of everything that decides the sprite's contents."""
        record = {"format": SPRITE_FORMAT, "object": object_name, "files": self._digest(object_name),
                  "viewpoint": viewpoint.to_json(), "lighting": lighting.to_json(),
                  "appearance": appearance.to_json(), "stable_pose": stable_pose,
                  "camera": {"K": self.camera.K.tolist(), "width": self.camera.width, "height": self.camera.height},
                  "supersample": self.supersample, "shading": "pixel centres", "culling": "closed meshes"}
        return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()

    def path(self, object_name: str, key: str) -> Path:
        return self.root / object_name / f"{key}.sprite"

    def get(self, object_name: str, viewpoint: Viewpoint, lighting: Lighting, appearance: Appearance,
            stable_pose: int = 0, key: str | None = None) -> Sprite:
        """The sprite of ``object_name`` resting in ``stable_pose`` from ``viewpoint``: cached or rendered.
        ``key``: its :meth:`key`, where the caller holds it already."""
        key = key or self.key(object_name, viewpoint, lighting, appearance, stable_pose)
        if key in self._memory:
            self.hits += 1
        return self._memory.get(key, lambda: self._read_or_render(object_name, key, viewpoint, lighting,
                                                                  appearance, stable_pose))

    def _read_or_render(self, object_name: str, key: str, viewpoint: Viewpoint, lighting: Lighting,
                        appearance: Appearance, stable_pose: int) -> Sprite:
        path = self.path(object_name, key)
        if path.is_file():
            try:
                sprite = load_sprite(path)
                self.hits += 1
                return sprite
            except (OSError, ValueError, KeyError, lz4.block.LZ4BlockError):
                pass  # unreadable entry: render it again and replace it
        renderer = sprite_renderer(self.supersample)
        if object_name in self._unlabelled:
            sprite = render_unlabelled_sprite(self._unlabelled[object_name], self.camera, viewpoint, lighting,
                                              appearance, renderer)
        else:
            sprite = render_sprite(self._asset(object_name), self.entries[object_name].primitive, self.camera,
                                   viewpoint, lighting, appearance, stable_pose, renderer)
        save_sprite(sprite, path)
        self.misses += 1
        return _sprite_from_arrays(*_sprite_arrays(sprite))  # as a later hit returns it: read-only
