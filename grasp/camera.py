"""The cell's RGB-D camera: a ZED-like stereo camera's left eye with registered depth, rendered by pybullet.

Images come from pybullet's TinyRenderer (the CPU renderer of DIRECT mode). Its view and projection
matrices are built from the camera's OpenCV intrinsics ``K`` and pose ``T_world_cam`` so that a
world point lands on the pixel :func:`synthgen.geometry.project_points` gives (pixel centres at integer
coordinates, see :func:`gl_projection_matrix`). Depth is metric, along the optical
axis, registered to the colour image; 0 marks a pixel without depth.

``--depth-noise zed`` models a stereo sensor: the depth error of stereo matching grows with distance
squared (``sigma_z = z^2 sigma_d / (f B)`` for baseline ``B`` and disparity noise ``sigma_d``), part of it
smooth across the image (matching windows), part per pixel and per frame; matching fails -- a hole --
where a glossy surface mirrors the light into the lens, in the occlusion band beside a depth edge
(seen by one eye only), and at random dropouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from synthgen.render.camera import make_camera
from synthgen.scene import Camera

DEPTH_NOISE_MODELS = ("none", "zed")
#: OpenCV camera frame (x right, y down, z forward) -> OpenGL eye frame (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
_TINY_OFFSET_PX = (0.0, 1.0)


@dataclass(frozen=True)
class CellLighting:
    """TinyRenderer's one light: where it is (unit vector toward it, world), colour and shading terms."""

    toward_light_world: tuple[float, float, float] = (0.3, -0.2, 1.0)
    colour_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    shadow: bool = True

    @staticmethod
    def sample(rng: np.random.Generator) -> "CellLighting":
        """A random light above the table: direction, colour temperature and strengths."""
        azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(35), np.radians(85))
        toward = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
        warmth = rng.uniform(-1.0, 1.0)  # -1 cool daylight .. +1 warm tungsten
        colour = np.clip([1.0 + 0.08 * warmth, 1.0, 1.0 - 0.15 * warmth], 0.0, 1.0)
        return CellLighting(tuple(float(x) for x in toward), tuple(float(x) for x in colour),
                            ambient=float(rng.uniform(0.4, 0.75)), diffuse=float(rng.uniform(0.2, 0.5)),
                            specular=float(rng.uniform(0.02, 0.3)), shadow=bool(rng.random() < 0.7))


@dataclass(frozen=True)
class RGBD:
    """One registered frame: colour, metric depth (0 = none) and the body id seen at each pixel (-1 = none)."""

    rgb: np.ndarray          # (H, W, 3) uint8
    depth_m: np.ndarray      # (H, W) float32, along the optical axis
    body_id: np.ndarray      # (H, W) int32


def zed_camera(T_world_cam: np.ndarray, preset: str = "zed-vga") -> Camera:
    """The ZED's left eye at ``preset`` resolution (intrinsics of :mod:`synthgen.render.camera`), posed."""
    return make_camera(preset).posed(T_world_cam)


def look_at(eye_world, target_world, up_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera at ``eye`` looking at ``target``; image up toward ``up``."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye_world, target_world, up_world))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)  # image +x (right) = forward x up
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the up vector is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def gl_view_matrix(camera: Camera) -> list[float]:
    """pybullet's view matrix (column-major 16) of ``camera``: world to OpenGL eye coordinates."""
    return (_CV_TO_GL @ camera.T_cam_world).T.reshape(-1).tolist()


def gl_projection_matrix(camera: Camera, near: float, far: float) -> list[float]:
    """pybullet's projection matrix (column-major 16) reproducing ``K`` exactly in TinyRenderer's images.

    TinyRenderer samples pixel centres at integer window coordinates and returns rows top first with
    row ``r`` at window ``y = H - 1 - r``, so (measured, and held by the round-trip test) the principal
    point moves by ``_TINY_OFFSET_PX`` = (0, 1) px instead of OpenGL's usual half pixel.
    """
    W, H = camera.width, camera.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * camera.fx / W
    P[0, 2] = 1.0 - 2.0 * (camera.cx + _TINY_OFFSET_PX[0]) / W
    P[1, 1] = 2.0 * camera.fy / H
    P[1, 2] = 2.0 * (camera.cy + _TINY_OFFSET_PX[1]) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P.T.reshape(-1).tolist()


def render(client, camera: Camera, lighting: CellLighting = CellLighting(), near: float = 0.05,
           far: float = 4.0) -> RGBD:
    """Render colour, registered depth and body ids from ``camera`` with TinyRenderer."""
    _, _, rgba, zbuf, seg = client.getCameraImage(
        camera.width, camera.height, gl_view_matrix(camera), gl_projection_matrix(camera, near, far),
        renderer=client.ER_TINY_RENDERER, lightDirection=list(lighting.toward_light_world),
        lightColor=list(lighting.colour_rgb), lightAmbientCoeff=lighting.ambient,
        lightDiffuseCoeff=lighting.diffuse, lightSpecularCoeff=lighting.specular,
        shadow=int(lighting.shadow))
    shape = (camera.height, camera.width)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[..., :3].copy()
    zbuf = np.asarray(zbuf, dtype=np.float64).reshape(shape)
    depth = far * near / (far - (far - near) * zbuf)  # window depth -> distance along the optical axis
    body = np.asarray(seg, dtype=np.int32).reshape(shape)
    depth = np.where(body >= 0, depth, 0.0).astype(np.float32)
    return RGBD(rgb, depth, body)


# --------------------------------------------------------------------------------------------------
# Depth noise


@dataclass(frozen=True)
class ZedDepthModel:
    """Parameters of the stereo depth model (ZED: 120 mm baseline)."""

    baseline_m: float = 0.12
    disparity_sigma_px: float = 0.25     # per pixel, per frame
    smooth_sigma_px: float = 0.15        # smooth across the image (matching windows), per frame
    glossy_cone_deg: float = 20.0        # mirror reflection of the light within this cone of the ray -> hole
    edge_jump_m: float = 0.02            # a depth edge larger than this leaves an occlusion band...
    edge_band_px: int = 3                # ...this wide
    dropout: float = 0.01                # random missing pixels


def surface_normals_cam(camera: Camera, depth_m: np.ndarray) -> np.ndarray:
    """Unit surface normals (H, W, 3), camera frame, facing the camera, from the depth image."""
    H, W = depth_m.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    z = depth_m.astype(np.float64)
    pts = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], axis=-1)
    du = np.gradient(pts, axis=1)
    dv = np.gradient(pts, axis=0)
    n = np.cross(dv, du)  # (down x right) points back toward the camera
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    return n


def view_holes(frame: RGBD, camera: Camera, glossy_ids: frozenset[int] = frozenset(),
               lighting: CellLighting = CellLighting(), params: ZedDepthModel = ZedDepthModel()) -> np.ndarray:
    """Where stereo matching fails in every frame of a still view: no surface, the occlusion band beside a
    depth edge, and a glossy surface mirroring the light into the lens (:func:`noisy_depth` adds dropouts)."""
    z = frame.depth_m.astype(np.float64)
    H, W = z.shape
    valid = z > 0
    # Occlusion band: the pixels just beyond a depth edge that the other eye cannot see.
    jump = np.zeros_like(valid)
    jump[:, 1:] = np.abs(np.diff(np.where(valid, z, 10.0), axis=1)) > params.edge_jump_m
    if params.edge_band_px > 0:
        jump = cv2.dilate(jump.astype(np.uint8), np.ones((1, 2 * params.edge_band_px + 1), np.uint8)) > 0
    holes = ~valid | jump
    if glossy_ids:
        glossy = np.isin(frame.body_id, list(glossy_ids)) & valid
        if glossy.any():
            n_cam = surface_normals_cam(camera, frame.depth_m)
            toward_light_cam = camera.T_cam_world[:3, :3] @ np.asarray(lighting.toward_light_world, float)
            toward_light_cam /= np.linalg.norm(toward_light_cam)
            u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
            to_eye = -np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
            to_eye /= np.linalg.norm(to_eye, axis=-1, keepdims=True)
            mirror = 2 * (n_cam @ toward_light_cam)[..., None] * n_cam - toward_light_cam
            holes |= glossy & ((mirror * to_eye).sum(-1) > np.cos(np.radians(params.glossy_cone_deg)))
    return holes


def noisy_depth(frame: RGBD, camera: Camera, model: str, rng: np.random.Generator,
                glossy_ids: frozenset[int] = frozenset(), lighting: CellLighting = CellLighting(),
                params: ZedDepthModel = ZedDepthModel(), holes: np.ndarray | None = None) -> np.ndarray:
    """The depth image one frame of the sensor would report (``model`` = 'none' returns it unchanged).

    ``holes``: :func:`view_holes` of ``frame`` (with these ``glossy_ids``, ``lighting`` and ``params``) when the
    caller has it -- a stream of one view computes it once for all its frames.
    """
    if model == "none":
        return frame.depth_m
    if model != "zed":
        raise ValueError(f"unknown depth noise model {model!r}; choose one of {DEPTH_NOISE_MODELS}")
    z = frame.depth_m.astype(np.float64)
    H, W = z.shape
    # Disparity noise in pixels -> depth noise z^2 / (f B) per pixel of disparity.
    coarse = rng.standard_normal((max(2, H // 24), max(2, W // 24)))
    smooth = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC) * params.smooth_sigma_px
    disparity_err = smooth + rng.standard_normal((H, W)) * params.disparity_sigma_px
    out = z + z**2 / (camera.fx * params.baseline_m) * disparity_err
    dropout = rng.random((H, W)) < params.dropout
    if holes is None:
        holes = view_holes(frame, camera, glossy_ids, lighting, params)
    return np.where(holes | dropout, 0.0, out).astype(np.float32)
