"""The pyrender back-end: a :class:`~synthgen.scene.Scene` -> RGBA, depth and per-object masks.

Pixels agree with :mod:`synthgen.geometry`'s OpenCV convention. OpenGL samples pixel ``i`` at ``i + 1/2``
while OpenCV puts its centre at ``i``; pyrender's ``IntrinsicsCamera`` passes ``cx, cy`` straight into
the GL projection, so the camera is given ``cx + 1/2, cy + 1/2`` and pixel ``(u, v)`` of the render is
then sampled exactly at OpenCV's ``(u, v)`` (``tests/test_render.py`` measures it).

Edges are anti-aliased by supersampling: the scene is rendered ``s x s`` finer (``s`` odd) and box
filtered, so alpha is the pixel's coverage; depth and masks are the fine sample at each pixel's centre,
i.e. exactly what an ``s = 1`` render samples. Shading is most of a frame's cost, so a renderer made with
``supersample_shading=False`` (the sprite cache's) shades each pixel once, at its centre, and
supersamples only the coverage, in a depth-only pass: alpha is the same, the colour of a pixel is its
centre's (an edge pixel whose centre misses the object takes its drawn neighbours' mean), and edges
inside the object -- a lid's rim against the side, a texture's lines -- are not anti-aliased. OSMesa reads back RGB only (``RenderFlags.RGBA`` gives
three channels there), so coverage comes from the depth buffer, never from a colour channel.

Material jitter is cheap per frame: an object's GL mesh (its upload, the costly part) is kept per
procedural texture, gloss is set on its material before each draw, and the hue rotation of
:class:`~synthgen.scene.Appearance` turns the object's shaded pixels, found by its fine coverage or
segmentation, before the box filter. Fragment shading is most of a frame's time on llvmpipe, and
pyrender's mesh shader loops over point and spot lights a scene never has (:class:`~synthgen.scene.Light`
is directional): :class:`DirectionalPrograms` compiles it without those loops, the same pixels in half
the time.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Mapping

import synthgen.gl  # noqa: F401  (selects OSMesa before pyrender imports PyOpenGL)

import cv2
import numpy as np
import pyrender
from pyrender.shader_program import ShaderProgram, ShaderProgramCache
import scipy.sparse
import scipy.sparse.csgraph
import trimesh
from OpenGL import GL

from synthgen.memory import (ASSET_BUDGET_BYTES, GL_MESH_BUDGET_BYTES, PAINTABLE_BUDGET_BYTES, BoundedCache,
                             array_bytes, mesh_bytes)
from synthgen.render.appearance import procedural_colours, procedural_texture_seed, rotate_hue, styled_mesh
from synthgen.render.dents import box_depth, dent_face
from synthgen.scene import Appearance, Camera, Scene

#: OpenCV camera axes (x right, y down, z forward) -> OpenGL's (x right, y up, z backward).
T_CV_GL = np.diag([1.0, -1.0, -1.0, 1.0])
Z_NEAR, Z_FAR = 0.01, 100.0


@dataclass(frozen=True, eq=False)
class RenderAsset:
    """A library object's canonical mesh (mesh frame, metres), its ``texture`` flag and labelled ``faces``
    (mesh frame) from primitive.json: where the mesh lies on a planar face it can have a gloss of its own
    (:attr:`Appearance.face_gloss`), and an upward box face can be dented."""

    name: str
    mesh: trimesh.Trimesh
    texture: str = "none"
    faces: tuple[dict, ...] = ()
    closed: bool = False  # a closed, outward surface: seen from outside, no back face shows


@dataclass(frozen=True, eq=False)
class Render:
    """One rendered frame of a scene's camera."""

    rgba: np.ndarray   # (H, W, 4) uint8, straight alpha = pixel coverage
    depth: np.ndarray  # (H, W) float32, metres along the optical axis at pixel centres, 0 where empty
    masks: np.ndarray  # (N, H, W) bool, object k of the scene visible at the pixel centre


#: Edges between faces meeting at more than this angle are creases: shading does not smooth across them.
CREASE_ANGLE = np.radians(30.0)


def prepare_asset(name: str, mesh: trimesh.Trimesh, texture: str = "none", faces=()) -> RenderAsset:
    """A render asset whose mesh is split along creases (:func:`split_creases`), so that smooth shading
    (interpolated vertex normals) keeps a can's rim and a box's edges sharp instead of rounding them."""
    closed = is_closed(mesh)
    if mesh.visual.kind != "face":
        mesh = split_creases(mesh, CREASE_ANGLE)
    return RenderAsset(name, mesh, texture, tuple(faces), closed)


def is_closed(mesh: trimesh.Trimesh) -> bool:
    """Whether ``mesh`` bounds a volume with its faces turned outward: watertight once vertices at one
    position are merged (texture seams split them), consistently wound, positive volume. From outside
    such a surface no back face is ever seen, so culling them halves the work and changes a pixel only
    where a silhouette grazes (one or two of a sprite's, measured on the demo library)."""
    merged = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    merged.merge_vertices(merge_tex=True, merge_norm=True)
    return bool(merged.is_watertight and merged.is_winding_consistent and merged.volume > 0)


def split_creases(mesh: trimesh.Trimesh, angle: float) -> trimesh.Trimesh:
    """``mesh`` with each vertex duplicated once per smooth patch it touches: patches are the faces
    connected across edges flatter than ``angle``. Faces, UVs, vertex colours and the one material are
    kept as they are. (``trimesh.graph.smooth_shade`` builds a submesh per patch, and each submesh copies
    the texture: a scan with thousands of loose faces took 16 GB and 40 s that way.)"""
    n_faces = len(mesh.faces)
    pairs = mesh.face_adjacency[mesh.face_adjacency_angles < angle]
    graph = scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_faces, n_faces))
    n_patches, patch = scipy.sparse.csgraph.connected_components(graph, directed=False)
    corner_keys = mesh.faces.astype(np.int64) * n_patches + patch[:, None]
    keys, new_faces = np.unique(corner_keys.ravel(), return_inverse=True)
    source_vertex = keys // n_patches
    visual = mesh.visual
    if visual.kind == "texture" and visual.uv is not None:
        visual = trimesh.visual.TextureVisuals(uv=np.asarray(visual.uv)[source_vertex], material=visual.material)
    elif visual.kind == "vertex":
        visual = trimesh.visual.ColorVisuals(vertex_colors=np.asarray(visual.vertex_colors)[source_vertex])
    else:
        visual = None
    return trimesh.Trimesh(mesh.vertices[source_vertex], new_faces.reshape(-1, 3), visual=visual, process=False)


def load_asset(entry) -> RenderAsset:
    """The render asset of a mesh-library entry (:class:`synthgen.meshes.library.LibraryEntry`): its
    render mesh (the canonical mesh, or its copy decimated to the render budget), prepared by
    :func:`prepare_asset`. Cached and uncached sprites both start here."""
    return prepare_asset(entry.name, entry.load_render_mesh(), entry.primitive.texture, entry.primitive.faces)


def asset_cache() -> BoundedCache:
    """A cache of render assets by object name, within :data:`~synthgen.memory.ASSET_BUDGET_BYTES`."""
    return BoundedCache(ASSET_BUDGET_BYTES, lambda asset: mesh_bytes(asset.mesh))


def _uint8(rgba: np.ndarray) -> np.ndarray:
    """Float RGBA, colour in levels and alpha in [0, 1], as uint8 RGBA (alpha is scaled in place)."""
    rgba[..., 3] *= 255.0
    return np.clip(np.rint(rgba), 0, 255).astype(np.uint8)


def _box_filter(fine: np.ndarray, s: int) -> np.ndarray:
    """The mean of each ``s x s`` block of a float32 image (OpenCV's area filter: exact for whole factors)."""
    if s == 1:
        return fine.copy()
    return cv2.resize(fine, (fine.shape[1] // s, fine.shape[0] // s), interpolation=cv2.INTER_AREA)


def _light_pose(direction_world) -> np.ndarray:
    """A pose whose -z axis (pyrender's light direction) is ``direction_world``."""
    z = -np.asarray(direction_world, dtype=float)
    z /= np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return T


#: The part of pyrender's mesh.frag that :class:`DirectionalPrograms` leaves out: point and spot lights.
_POINT_SPOT_LOOPS = ("    for (int i = 0; i < n_point_lights; i++) {", "    color.xyz += base_color.xyz * ambient_light;")


class _DirectionalProgram(ShaderProgram):
    """pyrender's shader program, its mesh fragment shader without the point- and spot-light loops."""

    def _load(self, shader_filename):
        text = super()._load(shader_filename)
        if shader_filename.endswith("mesh.frag"):
            start, end = (text.find(marker) for marker in _POINT_SPOT_LOOPS)
            if not 0 <= start < end:
                raise RuntimeError("pyrender's mesh.frag changed: update synthgen.render.renderer._POINT_SPOT_LOOPS")
            text = text[:start] + text[end:]
        return text


class DirectionalPrograms(ShaderProgramCache):
    """pyrender's program cache handing out :class:`_DirectionalProgram` for the mesh shader (before it
    is compiled: pyrender compiles a program when it first binds it)."""

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        program = super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
        if fragment_shader == "mesh.frag" and type(program) is ShaderProgram:
            program.__class__ = _DirectionalProgram
        return program


#: Side of the one OSMesa buffer every frame is drawn into (pixels). llvmpipe picks its fixed-point
#: rasterisation precision from the buffer's size, so a buffer that grew with the frames a process had
#: drawn made the same sprite differ by a few pixels between processes; with one fixed size a render
#: depends only on its scene. Larger frames are drawn tile by tile (principal-point-shifted windows).
BUFFER_PX = 1024


class Renderer:
    """Renders scenes through one OSMesa context (one per process: see :func:`shared_renderer`).

    Every frame, or tile of a frame, is drawn into the corner of one fixed ``BUFFER_PX`` square buffer
    through the GL viewport, so sprites of every size share one context and the meshes uploaded to it.
    """

    def __init__(self, supersample: int = 3, mesh_budget_bytes: int = GL_MESH_BUDGET_BYTES,
                 supersample_shading: bool = True, cull_closed: bool = False):
        if supersample < 1 or supersample % 2 == 0:
            raise ValueError(f"supersample must be an odd positive integer, got {supersample}")
        self.supersample = supersample
        self.supersample_shading = supersample_shading
        self.cull_closed = cull_closed  # cull back faces when every object is closed (the sprites' renderer)
        self._gl: pyrender.OffscreenRenderer | None = None
        # Values: (the asset's trimesh, its GL mesh, bytes, its materials' scanned roughness and metallic);
        # holding the trimesh keeps id(asset.mesh) unique.
        self._meshes: BoundedCache = BoundedCache(mesh_budget_bytes, lambda item: item[2])
        self._paintable: BoundedCache = BoundedCache(PAINTABLE_BUDGET_BYTES, lambda item: item.nbytes)
        self._uploaded: dict[int, pyrender.Mesh] = {}  # GL meshes in the context, by id

    def render(self, scene: Scene, assets: Mapping[str, RenderAsset]) -> Render:
        """Render ``scene`` (its camera's full image); ``assets`` maps each object name to its mesh."""
        s = self.supersample
        shaded_camera = scene.camera.supersampled(s) if self.supersample_shading else scene.camera
        gl_scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=list(scene.lighting.ambient_rgb))
        nodes, glosses = [], {}
        for obj in scene.objects:
            if obj.name not in assets:
                raise KeyError(f"scene object {obj.name!r} has no render asset")
            mesh = self._gl_mesh(assets[obj.name], obj.appearance, glosses, obj.T_world_obj)
            nodes.append(gl_scene.add(mesh, pose=obj.T_world_obj))
        for light in scene.lighting.lights:
            gl_scene.add(pyrender.DirectionalLight(color=list(light.colour_rgb), intensity=light.intensity),
                         pose=_light_pose(light.direction_world))
        camera_node = gl_scene.add(self._gl_camera(shaded_camera), pose=shaded_camera.T_world_cam @ T_CV_GL)

        cull = self.cull_closed and all(assets[obj.name].closed for obj in scene.objects)
        flags = pyrender.RenderFlags.NONE if cull else pyrender.RenderFlags.SKIP_CULL_FACES
        colour, depth_shaded = self._draw_tiled(gl_scene, camera_node, shaded_camera, flags)
        drawn = depth_shaded > 0
        if len(nodes) == 1:
            owner = drawn.view(np.uint8)  # 1 on the object, 0 elsewhere
        else:
            ids = {node: ((k + 1) & 255, (k + 1) >> 8, 0) for k, node in enumerate(nodes)}
            seg, _ = self._draw_tiled(gl_scene, camera_node, shaded_camera, flags | pyrender.RenderFlags.SEG, ids)
            owner = seg[..., 0].astype(np.int32) + (seg[..., 1].astype(np.int32) << 8)
        for k, obj in enumerate(scene.objects):
            if obj.appearance.hue_shift != 0.0:
                # Turning the whole frame keeps it contiguous (black, where nothing was drawn, stays black).
                turned = rotate_hue(colour, obj.appearance.hue_shift)
                colour = turned if len(nodes) == 1 else np.where((owner == k + 1)[..., None], turned, colour)

        if s == 1 and self.supersample_shading:
            # One sample a pixel: alpha is whether it was drawn, and colour is the clear colour 0 elsewhere
            # (the same bytes as the float path below, which cost a 640x480 scene frame 9 ms more in a
            # profile, measured once).
            rgba = np.dstack([colour, drawn.view(np.uint8) * np.uint8(255)])
            depth = depth_shaded
        elif self.supersample_shading:
            # Colour is the clear colour 0 where nothing was drawn, so it is already premultiplied by coverage.
            fine = np.empty((*depth_shaded.shape, 4), np.float32)
            fine[..., :3] = colour
            fine[..., 3] = drawn
            coarse = _box_filter(fine, s)
            coarse[..., :3] /= np.maximum(coarse[..., 3:], 1e-6)
            centre = (slice(s // 2, None, s), slice(s // 2, None, s))
            depth, owner = np.ascontiguousarray(depth_shaded[centre]), owner[centre]
            rgba = _uint8(coarse)
        else:
            fine_camera = scene.camera.supersampled(s)
            _, depth_fine = (None, depth_shaded) if s == 1 else self._draw_tiled(
                gl_scene, camera_node, fine_camera, flags | pyrender.RenderFlags.DEPTH_ONLY, colour=False, coverage=True)
            coarse = np.empty((*depth_shaded.shape, 4), np.float32)
            coarse[..., :3] = _fill_edges(colour, drawn)
            coarse[..., 3] = _box_filter((depth_fine > 0).astype(np.float32), s)
            depth = depth_shaded
            rgba = _uint8(coarse)
        masks = np.stack([owner == k + 1 for k in range(len(nodes))])
        return Render(rgba=rgba, depth=depth.astype(np.float32, copy=False), masks=masks)

    def draw_depth(self, objects, assets: Mapping[str, RenderAsset], clip_from_world: np.ndarray,
                   width: int, height: int) -> np.ndarray:
        """The GL window depth in [0, 1] (1 where nothing is drawn) of ``objects`` (ObjectPoses) drawn
        through ``clip_from_world``, any 4x4 projection (an oblique one for a light's shadow map), into a
        ``width`` x ``height`` frame of at most ``BUFFER_PX`` square; row 0 is the top (NDC y = +1)."""
        if width > BUFFER_PX or height > BUFFER_PX:
            raise ValueError(f"a depth pass is at most {BUFFER_PX} px square, not {width}x{height}")
        gl_scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0])
        glosses: dict = {}
        for obj in objects:
            gl_scene.add(self._gl_mesh(assets[obj.name], obj.appearance, glosses, obj.T_world_obj),
                         pose=obj.T_world_obj)
        gl_scene.add(_MatrixCamera(clip_from_world), pose=np.eye(4))
        flags = pyrender.RenderFlags.DEPTH_ONLY | pyrender.RenderFlags.SKIP_CULL_FACES
        _, linear = self._draw(gl_scene, width, height, flags, colour=False)
        return _MatrixCamera.window_depth(linear)

    @staticmethod
    def _gl_camera(camera: Camera) -> pyrender.IntrinsicsCamera:
        # +1/2: OpenCV pixel centres (see the module docstring).
        return pyrender.IntrinsicsCamera(fx=camera.fx, fy=camera.fy, cx=camera.cx + 0.5, cy=camera.cy + 0.5,
                                         znear=Z_NEAR, zfar=Z_FAR)

    def _gl_mesh(self, asset: RenderAsset, appearance: Appearance, glosses: dict,
                 T_world_obj: np.ndarray) -> pyrender.Mesh:
        """The pyrender mesh of ``asset`` posed at ``T_world_obj`` with ``appearance``'s gloss set on its
        materials (the coated part, where the mesh lies on a planar labelled face, its own) and its upward
        box face dented. The mesh is kept per procedural texture within a byte budget (styling and upload
        are the cost; a dented copy shares its materials and textures); hue is turned after the draw.
        ``glosses`` maps the meshes a scene uses so far to their gloss: a second object of the scene on
        the same mesh with another gloss gets a mesh of its own."""
        seed = procedural_texture_seed(appearance, asset.texture)
        gloss = (appearance.gloss, appearance.face_gloss)
        key = (asset.name, id(asset.mesh), seed)
        if glosses.get(key, gloss) != gloss:
            key += gloss
        glosses[key] = gloss

        def make():
            if seed is None:
                mesh, _ = _gl_geometry(asset, asset.mesh)
                nbytes = mesh_bytes(asset.mesh)
            else:
                paintable = self._paintable.get(id(asset.mesh), lambda: _Paintable.of(asset, seed))
                mesh, nbytes = paintable.painted(seed), paintable.nbytes
            roles = [(p.material.roughnessFactor, p.material.metallicFactor, k == 1) for k, p in enumerate(mesh.primitives)]
            return asset.mesh, mesh, nbytes, roles

        _, mesh, _, roles = self._meshes.get(key, make)
        for primitive, (roughness, metallic, coated) in zip(mesh.primitives, roles):
            own = appearance.face_gloss if coated and appearance.face_gloss is not None else appearance.gloss
            if own is not None:
                roughness, metallic = 1.0 - 0.85 * own, 0.4 * own
            primitive.material.roughnessFactor, primitive.material.metallicFactor = roughness, metallic
        face = _upward_rectangle(asset.faces, T_world_obj) if appearance.dented else None
        if face is not None:
            mesh = _dented(mesh, face, box_depth(asset.faces, face), appearance)
        return mesh

    def _draw_tiled(self, gl_scene: pyrender.Scene, camera_node, camera: Camera, flags, seg_node_map=None,
                    colour: bool = True, coverage: bool = False):
        """Draw ``camera``'s frame in tiles of at most ``BUFFER_PX``: ``(colour (H, W, 3), depth (H, W))``
        (colour left black unless ``colour``; depth as :meth:`_draw` reads it)."""
        read_colour = colour
        colour = np.zeros((camera.height, camera.width, 3), np.uint8)
        depth = np.zeros((camera.height, camera.width), np.float32)
        for y0 in range(0, camera.height, BUFFER_PX):
            for x0 in range(0, camera.width, BUFFER_PX):
                tile = camera.window(x0, y0, min(BUFFER_PX, camera.width - x0), min(BUFFER_PX, camera.height - y0))
                camera_node.camera = self._gl_camera(tile)
                rows, cols = slice(y0, y0 + tile.height), slice(x0, x0 + tile.width)
                tile_colour, depth[rows, cols] = self._draw(gl_scene, tile.width, tile.height, flags, seg_node_map,
                                                            read_colour, coverage)
                if read_colour:
                    colour[rows, cols] = tile_colour
        return colour, depth

    def _keep_uploaded(self, gl_scene: pyrender.Scene) -> None:
        """Make pyrender upload only the meshes of ``gl_scene`` not yet in GL, and free only those the
        mesh cache has dropped (call with the context current).

        pyrender frees every mesh and texture that the frame it draws does not use, so each sprite of
        another object than the one before uploaded its mesh and texture again (a 1536 x 1024 texture
        and its mipmaps: about 30 ms on llvmpipe). It decides from what it believes is uploaded
        (``_meshes``, ``_mesh_textures``): told the scene's meshes already in GL, it adds the rest and
        frees nothing; this method frees the dropped ones itself."""
        kept = {id(item[1]) for item in self._meshes.values()} | {id(m) for m in gl_scene.meshes}
        dropped = [self._uploaded.pop(k) for k in list(self._uploaded) if k not in kept]
        if dropped:
            live = [self._uploaded[k] for k in kept if k in self._uploaded] + list(gl_scene.meshes)
            in_use = {t for m in live for p in m.primitives for t in p.material.textures}  # dented copies share
            for mesh in dropped:
                for primitive in mesh.primitives:
                    primitive.delete()
                    for texture in primitive.material.textures - in_use:
                        if texture._in_context():
                            texture.delete()
        gl = self._gl._renderer
        gl._meshes = {m for m in gl_scene.meshes if id(m) in self._uploaded}
        gl._mesh_textures = {t for m in gl_scene.meshes for p in m.primitives for t in p.material.textures
                             if t._in_context()}
        self._uploaded.update((id(m), m) for m in gl_scene.meshes)

    def _draw(self, gl_scene: pyrender.Scene, width: int, height: int, flags, seg_node_map=None,
              colour: bool = True, coverage: bool = False):
        """Draw a frame of at most ``BUFFER_PX`` square into the shared context: ``(colour, depth)``,
        colour None unless ``colour``; with ``coverage`` depth is only 1 where something was drawn, 0
        elsewhere (pyrender would linearise every depth)."""
        if self._gl is None:
            self._gl = pyrender.OffscreenRenderer(BUFFER_PX, BUFFER_PX)
            self._gl._renderer._program_cache = DirectionalPrograms()
        gl = self._gl
        gl._platform.make_current()
        self._keep_uploaded(gl_scene)
        if gl._platform.supports_framebuffers():  # EGL: pyrender resizes its framebuffer itself
            gl.viewport_width, gl.viewport_height = width, height
            out = gl.render(gl_scene, flags, seg_node_map)
            if flags & pyrender.RenderFlags.DEPTH_ONLY:  # pyrender returns the depth alone
                return None, out
            return out if colour else (None, out[1])
        try:
            # Clear and draw only the corner in use, not the whole (larger) buffer.
            GL.glEnable(GL.GL_SCISSOR_TEST)
            GL.glScissor(0, 0, width, height)
            gl._renderer.viewport_width, gl._renderer.viewport_height = width, height
            gl._renderer.render(gl_scene, flags, seg_node_map)
            if coverage:
                GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, 0)
                GL.glReadBuffer(GL.GL_FRONT)
                raw = np.frombuffer(GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT),
                                    np.float32).reshape(height, width)[::-1]
                depth = (raw < 1.0).astype(np.float32)
            else:
                depth = gl._renderer.read_depth_buf()
            colour = gl._renderer.read_color_buf() if colour else None
        finally:
            gl._platform.make_uncurrent()
        return colour, depth


class _MatrixCamera(pyrender.Camera):
    """A pyrender camera whose projection is a given clip-from-eye matrix.

    pyrender reads its depth buffer back as a perspective camera's distance ``2 n f / (f + n - z (f - n))``
    of the NDC depth ``z``; with ``n, f = 1, 2`` that is ``4 / (3 - z)`` in [1, 2], which
    :meth:`window_depth` turns back into the window depth exactly (to float rounding).
    """

    def __init__(self, projection: np.ndarray):
        super().__init__(znear=1.0, zfar=2.0)
        self._projection = np.asarray(projection, dtype=np.float64)

    @staticmethod
    def window_depth(linear: np.ndarray) -> np.ndarray:
        ndc = 3.0 - 4.0 / np.where(linear > 0, linear, 1.0)
        return np.where(linear > 0, (ndc + 1.0) / 2.0, 1.0).astype(np.float32)

    def get_projection_matrix(self, width=None, height=None) -> np.ndarray:
        return self._projection


def _coated_faces(mesh: trimesh.Trimesh, faces: tuple[dict, ...]) -> np.ndarray | None:
    """Which faces of ``mesh`` lie on a planar labelled face (within 2 mm or 2 % of its size, facing
    within 25 degrees of its normal): a can's lids, a carton's sides. None when there are none."""
    planes = [f for f in faces if f["shape"] in ("circle", "rectangle")]
    if not planes:
        return None
    tolerance = max(0.002, 0.02 * float(np.ptp(mesh.vertices, axis=0).max()))
    centres, normals = mesh.triangles_center, mesh.face_normals
    on = np.zeros(len(mesh.faces), bool)
    for f in planes:
        n = np.asarray(f["normal"], float) / np.linalg.norm(f["normal"])
        on |= (np.abs((centres - np.asarray(f["centre"], float)) @ n) < tolerance) & (normals @ n > math.cos(
            math.radians(25.0)))
    return on if on.any() else None


def _triangles(primitive) -> np.ndarray:
    """A pyrender primitive's triangles as vertex indices (non-indexed ones numbered in order; pyrender
    stores indices as float32)."""
    if primitive.indices is not None:
        return np.asarray(primitive.indices).reshape(-1, 3).astype(np.int64)
    return np.arange(len(primitive.positions)).reshape(-1, 3)


def _gl_geometry(asset: RenderAsset, styled: trimesh.Trimesh) -> tuple[pyrender.Mesh, list[np.ndarray]]:
    """The pyrender mesh of ``styled`` (``asset``'s mesh as :func:`styled_mesh` makes it), its coated faces
    apart (:func:`_coat`), and for each primitive the vertex of ``styled`` behind each of its vertices."""
    smooth = asset.mesh.visual.kind != "face"
    mesh = pyrender.Mesh.from_trimesh(styled, smooth=smooth)
    source = np.arange(len(styled.vertices)) if smooth else styled.faces.ravel()  # from_trimesh's vertex order
    mesh, used = _coat(mesh, _coated_faces(styled, asset.faces))
    return mesh, [source[u] for u in used]


@dataclass(frozen=True, eq=False)
class _Paintable:
    """An asset's GL geometry as procedural textures paint it -- subdivided, normals computed, coated faces
    apart -- built once per asset: each texture seed then only colours its vertices (building the geometry
    again was a quarter of a fresh sprite's time, measured once; ``bench dataset`` prints a sprite's CPU time)."""

    source: trimesh.Trimesh     # the asset's mesh, held so that the id it is kept under stays unique
    vertices: np.ndarray        # of the subdivided mesh, where the pattern is evaluated
    mesh: pyrender.Mesh         # painted with the first seed (materials and geometry shared as a template)
    sources: list[np.ndarray]   # per primitive, the subdivided mesh's vertex behind each of its vertices
    nbytes: int

    @classmethod
    def of(cls, asset: RenderAsset, seed: int) -> "_Paintable":
        styled = styled_mesh(asset.mesh, seed)
        mesh, sources = _gl_geometry(asset, styled)
        nbytes = array_bytes(styled.vertices, *sources, *(a for p in mesh.primitives
                                                           for a in (p.positions, p.normals, p.indices)))
        return cls(asset.mesh, np.asarray(styled.vertices), mesh, sources, nbytes)

    def painted(self, seed: int) -> pyrender.Mesh:
        """A mesh of this geometry coloured by texture ``seed``, with materials of its own: exactly
        :func:`_gl_geometry` of ``styled_mesh(mesh, seed)``."""
        colours = procedural_colours(self.vertices, seed)
        return pyrender.Mesh([pyrender.Primitive(positions=p.positions, normals=p.normals, color_0=colours[source],
                                                 indices=p.indices, material=copy.copy(p.material), mode=p.mode)
                              for p, source in zip(self.mesh.primitives, self.sources)])


def _coat(mesh: pyrender.Mesh, coated: np.ndarray | None) -> tuple[pyrender.Mesh, list[np.ndarray]]:
    """``mesh`` (one primitive) as two: the faces not ``coated``, and the coated ones with a copy of the
    material (the same textures) whose gloss is set apart. Each keeps only the vertices it uses (llvmpipe
    shades every vertex of a draw's buffer). Also, per primitive returned, the input vertex of each of its
    vertices."""
    if coated is None or len(mesh.primitives) != 1:
        return mesh, [np.arange(len(p.positions)) for p in mesh.primitives]
    (p,) = mesh.primitives
    triangles = _triangles(p)
    parts, sources = [], []
    for selected, material in ((~coated, p.material), (coated, copy.copy(p.material))):
        used, indices = np.unique(triangles[selected], return_inverse=True)
        pick = (lambda a: None if a is None else np.asarray(a)[used])  # noqa: E731
        parts.append(pyrender.Primitive(positions=pick(p.positions), normals=pick(p.normals),
                                        texcoord_0=pick(p.texcoord_0), color_0=pick(p.color_0),
                                        indices=indices.reshape(-1, 3), material=material, mode=p.mode))
        sources.append(used)
    return pyrender.Mesh(parts), sources


def _upward_rectangle(faces: tuple[dict, ...], T_world_obj: np.ndarray) -> dict | None:
    """The rectangle face of ``faces`` that points up (within 10 degrees) in the pose ``T_world_obj``."""
    R = np.asarray(T_world_obj, float)[:3, :3]
    for f in faces:
        if f["shape"] == "rectangle" and (R @ np.asarray(f["normal"], float))[2] > math.cos(math.radians(10.0)):
            return f
    return None


def _dented(mesh: pyrender.Mesh, face: dict, depth_m: float, appearance: Appearance) -> pyrender.Mesh:
    """A copy of ``mesh`` with ``face`` dented (:func:`~synthgen.render.dents.dent_face`), normals
    recomputed, materials (and so textures) shared."""
    primitives = []
    for p in mesh.primitives:
        positions = dent_face(p.positions, face, depth_m, appearance.sag_m, appearance.squeeze).astype(np.float32)
        normals = None if p.normals is None else trimesh.Trimesh(
            positions, _triangles(p), process=False).vertex_normals.astype(np.float32)
        primitives.append(pyrender.Primitive(positions=positions, normals=normals, texcoord_0=p.texcoord_0,
                                             color_0=p.color_0, indices=p.indices, material=p.material, mode=p.mode))
    return pyrender.Mesh(primitives)


def _fill_edges(colour: np.ndarray, drawn: np.ndarray) -> np.ndarray:
    """``colour`` (uint8) as float32, pixels where nothing was drawn at the centre given the mean colour
    of the drawn ones around them (3, 5, then 9 px boxes): the colour an edge pixel whose centre misses
    the object shows in proportion to its coverage."""
    known = drawn.astype(np.float32)
    out = colour.astype(np.float32) * known[..., None]
    for side in (3, 5, 9):
        missing = known == 0
        if not missing.any():
            break
        weight = cv2.boxFilter(known, -1, (side, side), normalize=False)
        total = cv2.boxFilter(out, -1, (side, side), normalize=False)
        fill = missing & (weight > 0)
        out[fill] = total[fill] / weight[fill][:, None]
        known = np.where(fill, 1.0, known).astype(np.float32)
    return out


_SHARED: dict[tuple[int, bool, bool], Renderer] = {}


def shared_renderer(supersample: int = 3, supersample_shading: bool = True, cull_closed: bool = False) -> Renderer:
    """This process's renderer (one GL context per process and set of settings)."""
    key = (supersample, supersample_shading, cull_closed)
    if key not in _SHARED:
        _SHARED[key] = Renderer(supersample, supersample_shading=supersample_shading, cull_closed=cull_closed)
    return _SHARED[key]
