"""Scene-mode benchmark: images/s of ``render --mode scene`` on 2 workers at 640x480 with shadows, CPU time
per image (the robust figure where other jobs share the cores), pyrender's own shadow mapping against the
light maps used instead, label exactness in settled scenes, and the plain-photo choice.

Inputs are those of the user path where they are present: the ten textured YCB cans and boxes of
``../shared/data/ycb-textured`` (imported as ``synthgen meshes add`` does, each kind fitted) and the real
backgrounds of ``../shared/data/backgrounds-real``, with the held-out frames' camera (640x480, fx 1067); else
the demo library and demo backgrounds. Rates are marginal over two runs, as in ``bench dataset``.

The plain-photo choice is measured by a cheap proxy of realism: the detail left in the table around the
objects (mean |Laplacian| of the grey image off the objects) in each variant, against the same measure of
real camera frames (``../shared/data/real-dev``, YCB-Video: cans and boxes on tables, 640x480).
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import synthgen.gl  # noqa: F401  (selects OSMesa before pyrender imports PyOpenGL)

import cv2
import numpy as np
import pyrender
from OpenGL import GL

from bench import SHARED, Row, add_textured_scans
from bench.bench_dataset import _inputs, _rate
from synthgen.dataset.backgrounds import import_backgrounds
from synthgen.dataset.augment import photometric
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.scene_mode import SUPERSAMPLE, SceneImageMaker, scene_labels
from synthgen.render.camera import make_camera
from synthgen.render.exactness import (BODY_RGB, MARK_LIGHTING, MARK_RGB, coverage_accuracy, marked_object,
                                       seen_whole)
from synthgen.render.renderer import Renderer, T_CV_GL, _light_pose, shared_renderer
from synthgen.render.scene_settle import drop_poses, rigid_body, settle
from synthgen.render.shadows import shadow_maps
from synthgen.render.viewpoints import Viewpoint
from synthgen.scene import ObjectPose, Scene

USER_CAMERA = dict(camera="custom", width=640, height=480, fx=1067.0)
SIZES = (32, 192)  # a window of 160 images: start-up varies by a second or two between runs
SAMPLE = 32  # images of the configuration that the per-frame figures may draw


def _user_inputs(tmp: Path) -> tuple[Path, Path, str]:
    """The user path's library and backgrounds where the shared data is here, else the demo ones."""
    if not (SHARED / "ycb-textured").is_dir() or not (SHARED / "backgrounds-real").is_dir():
        return _inputs(tmp)
    add_textured_scans(tmp / "ycb")
    import_backgrounds(SHARED / "backgrounds-real", tmp / "real-backgrounds")
    return tmp / "ycb", tmp / "real-backgrounds", "the 10 textured YCB cans and boxes on the real backgrounds"


def _shadow_pass_cost(maker: SceneImageMaker, n: int) -> tuple[float, float, float]:
    """CPU ms per frame of the scene colour pass without shadows, with pyrender's SHADOWS_DIRECTIONAL, and
    of the light maps that replace the latter (same scenes)."""
    renderer = Renderer(SUPERSAMPLE)
    plain = shadowed = maps = 0.0
    flags = pyrender.RenderFlags.SKIP_CULL_FACES
    for index in range(n):
        scene, _, items, _, _ = maker.scene(index)
        assets = {item.asset.name: item.asset for item in items}
        gl_scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=list(scene.lighting.ambient_rgb))
        glosses: dict = {}
        for obj in scene.objects:
            gl_scene.add(renderer._gl_mesh(assets[obj.name], obj.appearance, glosses, obj.T_world_obj),
                         pose=obj.T_world_obj)
        for light in scene.lighting.lights:
            gl_scene.add(pyrender.DirectionalLight(color=list(light.colour_rgb), intensity=light.intensity),
                         pose=_light_pose(light.direction_world))
        gl_scene.add(renderer._gl_camera(scene.camera), pose=scene.camera.T_world_cam @ T_CV_GL)
        size = (scene.camera.width, scene.camera.height)
        renderer._draw(gl_scene, *size, flags)  # uploads
        t = time.process_time()
        renderer._draw(gl_scene, *size, flags)
        plain += time.process_time() - t
        t = time.process_time()
        renderer._gl._platform.make_current()
        GL.glScissor(0, 0, 2048, 2048)  # pyrender's shadow pass draws into a 2048 px map: no clipping
        gl = renderer._gl
        gl._renderer.viewport_width, gl._renderer.viewport_height = size
        gl._renderer.render(gl_scene, flags | pyrender.RenderFlags.SHADOWS_DIRECTIONAL)
        gl._renderer.read_color_buf()
        gl._platform.make_uncurrent()
        shadowed += time.process_time() - t
        casters = {item.asset.name: maker.caster(item.asset) for item in items}
        t = time.process_time()
        shadow_maps(maker.renderer, scene.objects, casters, scene.lighting)
        maps += time.process_time() - t
    return plain / n * 1e3, shadowed / n * 1e3, maps / n * 1e3


def _edge_write_cost(maker: SceneImageMaker, n: int, repeats: int = 20) -> tuple[float, float]:
    """CPU ms of writing a blurred frame's silhouette-edge pixels into the frame (scene mode's edge
    anti-aliasing) with ``cv2.copyTo``, as scene mode does, and with boolean-mask assignment, as it did
    (same frames and edges; the bytes are checked equal)."""
    copy_s = mask_s = 0.0
    kernel = np.ones((3, 3), np.uint8)
    for index in range(n):
        image, _, scene, _ = maker.compose(index)
        masks = maker.renderer.render(scene, {o.name: maker.asset(o.name) for o in scene.objects}).masks
        ids = np.zeros(masks.shape[1:], np.uint8)
        for k, mask in enumerate(masks):
            ids[mask] = k + 1
        edge = cv2.dilate(ids, kernel) != cv2.erode(ids, kernel)
        edge_u8, blurred = edge.astype(np.uint8), cv2.GaussianBlur(image, (3, 3), 0)
        by_copy, by_mask = image.copy(), image.copy()
        t = time.process_time()
        for _ in range(repeats):
            cv2.copyTo(blurred, edge_u8, by_copy)
        copy_s += time.process_time() - t
        t = time.process_time()
        for _ in range(repeats):
            by_mask[edge] = blurred[edge]
        mask_s += time.process_time() - t
        assert np.array_equal(by_copy, by_mask)
    return copy_s / (n * repeats) * 1e3, mask_s / (n * repeats) * 1e3


def _label_accuracy(n: int) -> list:
    """Centre and size errors of fully seen top faces in settled scenes of marked objects (as the test)."""
    can_asset, can_primitive = marked_object("cylinder", {"radius": 0.03, "height": 0.09})
    box_asset, box_primitive = marked_object("box", {"extents": [0.1, 0.07, 0.05]})
    names = ("can_a", "box", "can_b")
    assets = {"can_a": can_asset, "box": box_asset, "can_b": can_asset}
    primitives = {"can_a": can_primitive, "box": box_primitive, "can_b": can_primitive}
    bodies = [rigid_body(name, assets[name].mesh) for name in names]
    camera = make_camera("custom", USER_CAMERA["width"], USER_CAMERA["height"], USER_CAMERA["fx"])
    results = []
    for seed in range(n):
        rng = np.random.default_rng([21, seed])
        poses = settle(bodies, drop_poses(bodies, [np.eye(4)] * 3, rng, spread_m=(0.05, 0.08), max_tilt=0.05))
        centre = np.mean([T[:3, 3] for T in poses], axis=0)
        view = Viewpoint(math.radians(rng.uniform(30, 90)), rng.uniform(0, 2 * math.pi), rng.uniform(0.6, 1.2),
                         rng.uniform(-math.pi, math.pi))
        scene = Scene(camera.posed(view.T_world_cam(centre)), tuple(ObjectPose(k, T) for k, T in zip(names, poses)),
                      MARK_LIGHTING)
        render = shared_renderer(SUPERSAMPLE).render(scene, assets)
        rgb = render.rgba[..., :3].astype(np.float64)
        mark, body = rgb @ np.array(MARK_RGB, float) / 255.0, rgb @ np.array(BODY_RGB, float) / 255.0
        share = np.divide(mark, mark + body, out=np.zeros_like(mark), where=(mark + body) > 0)
        for label in scene_labels(scene, primitives, render.depth, render.masks, 0.99):
            k = names.index(label.object)
            if label.face == primitives[label.object].faces[0]["name"] and label.rbox[3] >= 12 and \
                    seen_whole(label.polygon_px, render.masks, k):
                results.append(coverage_accuracy(share * render.masks[k], label.rbox, label.shape))
    return results


def _table_detail(image: np.ndarray, table: np.ndarray) -> float:
    """Mean |Laplacian| of the grey image over the ``table`` pixels, 4 px away from anything else."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    detail = np.abs(cv2.Laplacian(grey, cv2.CV_32F))
    return float(detail[cv2.erode(table.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)].mean())


def _real_table_detail(folder: Path) -> tuple[float, int]:
    """Table detail of real RGB-D frames (``NNNNNN-color.png``, ``-depth.png`` in 0.1 mm, YCB-Video's
    camera): the table is the pixels within 1 cm of the plane RANSAC finds in the depth (the objects
    stand off it; no share of inliers is demanded, the frames are crowded)."""
    from synthgen.geometry import deproject_points
    from synthgen.realdata.table_plane import ransac_plane

    K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
    details = []
    for colour in sorted(folder.glob("*-color.png")):
        depth = cv2.imread(str(colour).replace("-color", "-depth"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1e4
        v, u = np.nonzero(depth > 0)
        points = deproject_points(K, np.eye(4), np.column_stack([u, v]), depth[v, u])
        n, d, _ = ransac_plane(points, 0.005, np.random.default_rng(0))
        table = np.zeros(depth.shape, bool)
        table[v, u] = np.abs(points @ n - d) < 0.01
        details.append(_table_detail(cv2.imread(str(colour)), table))
    return (float(np.mean(details)) if details else math.nan), len(details)


def _plain_photo_figures(config: RenderConfig, n: int) -> tuple[float, float, float, float]:
    """(table detail before and after the photometric augmentation, share of the image showing the
    photo, CPU ms per composed image) over ``n`` images of ``config``."""
    maker = SceneImageMaker(config)
    maker.compose(0)  # caches warm
    details, augmented, shares, cpu = [], [], [], 0.0
    for index in range(1, n + 1):
        t = time.process_time()
        image, _, scene, rng = maker.compose(index)
        cpu += time.process_time() - t
        shares.append(maker.scene(index)[1].photo_share)
        table = ~maker.renderer.render(scene, {o.name: maker.asset(o.name) for o in scene.objects}).masks.any(axis=0)
        details.append(_table_detail(image, table))
        augmented.append(_table_detail(photometric(image, rng), table))
    return float(np.mean(details)), float(np.mean(augmented)), float(np.mean(shares)), cpu / n * 1e3


def run() -> list[Row]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-scene-") as tmp:
        tmp = Path(tmp)
        meshes, backgrounds, what = _user_inputs(tmp)
        camera = USER_CAMERA if "YCB" in what else dict(camera="default")
        config = RenderConfig(meshes=meshes, backgrounds=backgrounds, out=tmp / "out", n=1, seed=0, workers=2,
                              mode="scene", **camera)
        load = os.getloadavg()[0]
        rate, start, cpu = _rate(config, SIZES, tmp / "rate")
        load = max(load, os.getloadavg()[0])
        sample = config.replace(n=SAMPLE)  # the images the per-frame figures below draw (1..24)
        plain_ms, pyrender_ms, maps_ms = _shadow_pass_cost(SceneImageMaker(sample), 12)
        copy_ms, mask_ms = _edge_write_cost(SceneImageMaker(sample), 8)
        plain = {variant: _plain_photo_figures(sample.replace(plain_photo=variant), 24)
                 for variant in ("backdrop", "texture")}
        load = max(load, os.getloadavg()[0])
    real_detail, real_frames = _real_table_detail(SHARED / "real-dev") if (SHARED / "real-dev").is_dir() else (math.nan, 0)
    setting = f"640x480 JPEG, shadows, 1-6 objects, 2 workers, {what}"
    shared = f"load average up to {load:.1f} on {os.cpu_count()} cores during the run (other jobs share them)"
    rows += [
        Row("images/s, --mode scene", rate, "img/s", f"{setting}; goal >= 20; marginal over "
            f"{SIZES[1] - SIZES[0]} images; {shared}"),
        Row("CPU time per image, --mode scene", cpu * 1e3, "ms",
            f"all processes; {2 / cpu:.1f} img/s would fill 2 idle cores (20 img/s needs <= 100 ms)"),
        Row("worker start-up + COCO assembly per run, --mode scene", start, "s", "intercept of the two runs"),
        Row("colour pass, no shadows", plain_ms, "ms CPU", "one scene-mode frame (objects only), 12 scenes"),
        Row("colour pass with pyrender SHADOWS_DIRECTIONAL", pyrender_ms, "ms CPU",
            f"+{pyrender_ms - plain_ms:.0f} ms: 36 shadow-map taps per light per fragment, and no table to catch them"),
        Row("light maps (what scene mode does instead)", maps_ms, "ms CPU",
            "depth passes of the casters along each light + contact shadows, before the catcher's ratios"),
        Row("silhouette-edge write, cv2.copyTo", copy_ms, "ms CPU",
            f"boolean-mask assignment (the write before): {mask_ms:.2f} ms on the same 8 frames, same bytes"),
    ]
    results = _label_accuracy(16)
    centre = np.array([r.centre_error_px for r in results])
    size = np.abs(np.array([[r.major_error_px, r.minor_error_px] for r in results])).max(axis=1)
    rows += [
        Row("scene labels: top-face centre error, median", float(np.median(centre)), "px",
            f"max {centre.max():.3f} px over {len(results)} fully seen faces of settled marked objects, "
            "user camera, 0.6-1.2 m, elevation 30-90 deg (coverage of the rendered face vs its label)"),
        Row("scene labels: top-face size error, max", float(size.max()), "px", f"median {np.median(size):.3f} px"),
    ]
    for variant, (value, augmented, share, ms) in plain.items():
        rows += [
            Row(f"--plain-photo {variant}: table detail, mean |Laplacian| off the objects", value, "grey/px",
                f"{augmented:.2f} after the photometric augmentation; real frames' tables (real-dev, {real_frames} "
                f"frames, table from their depth): {real_detail:.2f}; {ms:.0f} ms CPU per image composed"),
            Row(f"--plain-photo {variant}: share of the image showing the photo itself", share, "",
                "the rest is its mirror image (texture: where the table seen reaches past the photo)"),
        ]
    return rows
