"""Dataset benchmark: images/s of ``synthgen render`` on 640x480 JPEG, 1-6 objects, 2 workers, every
option at its default (distractors, realism, 64 views per object in the train split): a fresh dataset of
:data:`FRESH` images from an empty sprite cache, then the same renders with the cache warm, and with it
off (the naive pipeline: every object of every image rendered); and how exact labels stay once sprites
are scaled and moved into an image.

Warm and naive rates are marginal: (n_large - n_small) / (t_large - t_small) for two runs of each, so
worker start-up and COCO assembly (reported on their own) do not dilute them; the fresh rate is the
whole command, start-up included, as a user sees it. The machine may be shared: CPU time per image
(all processes) is the robust figure, and the load average during the run is reported beside it.
"""

from __future__ import annotations

import math
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import Row
from synthgen.dataset.backgrounds import demo_backgrounds, image_files
from synthgen.dataset.composite import SpritePixels, prepare
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.writer import render
from synthgen.geometry import transform_rbox
from synthgen.render.camera import make_camera
from synthgen.render.exactness import MARK_LIGHTING, face_accuracy, marked_object
from synthgen.render.labels import FaceLabel
from synthgen.render.sprites import Sprite, render_sprite
from synthgen.render.viewpoints import ViewSpec, sample_viewpoint
from synthgen.scene import Appearance

ROOT = Path(__file__).resolve().parents[1]
FRESH = 1500
WARM = (100, 1100)
NAIVE = (4, 28)


def _inputs(tmp: Path) -> tuple[Path, Path, str]:
    """The project's mesh library and backgrounds, or demo ones built here when those folders are empty."""
    from synthgen.meshes import load_library
    from synthgen.meshes.demo import demo

    meshes, backgrounds, what = ROOT / "meshes", ROOT / "backgrounds", "meshes/"
    if not (meshes.is_dir() and load_library(meshes)):
        meshes, what = tmp / "meshes", "the demo library"
        demo(meshes)
    if not (backgrounds.is_dir() and image_files(backgrounds)):
        backgrounds = tmp / "backgrounds"
        demo_backgrounds(backgrounds, n=8)
    return meshes, backgrounds, f"{len(load_library(meshes))} objects of {what}"


def _cpu_s() -> float:
    """CPU seconds used so far by this process and its finished children (the render workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _timed_render(config: RenderConfig) -> tuple[float, float]:
    """(wall s, CPU s) of one render."""
    t0, c0 = time.perf_counter(), _cpu_s()
    render(config)
    return time.perf_counter() - t0, _cpu_s() - c0


def _rate(config: RenderConfig, sizes: tuple[int, int], out: Path) -> tuple[float, float, float]:
    """(images/s, intercept s, CPU s per image), marginal over two runs of ``sizes`` images."""
    (t0, c0), (t1, c1) = (_timed_render(config.replace(n=n, out=out / f"n{n}")) for n in sizes)
    rate = (sizes[1] - sizes[0]) / (t1 - t0)
    return rate, t0 - sizes[0] / rate, (c1 - c0) / (sizes[1] - sizes[0])


def _pasted_accuracy(kind: str, dims: dict, n: int, rng: np.random.Generator) -> list:
    """Label accuracy of marked sprites after the compositor's scale and sub-pixel move (0.83-1.2x).

    The warped sprite (premultiplied, so coverage interpolates linearly) is measured against the label
    moved by the same map, exactly as :func:`synthgen.render.exactness.face_accuracy` measures renders.
    """
    asset, primitive = marked_object(kind, dims)
    camera = make_camera()
    results = []
    for _ in range(n):
        sprite = render_sprite(asset, primitive, camera, sample_viewpoint(ViewSpec.parse("20:90", "0.4:1.2"), rng),
                               MARK_LIGHTING, Appearance())
        if not sprite.faces:
            continue
        scale = math.exp(rng.uniform(-1, 1) * math.log(1.2))
        p = prepare(SpritePixels.of(sprite), scale, 1.0, rng)
        alpha = p.bgra[..., 3:4]
        rgb = np.divide(p.bgra[..., 2::-1], alpha, out=np.zeros_like(p.bgra[..., :3]), where=alpha > 0)
        rgba = np.clip(np.rint(np.concatenate([rgb, alpha], axis=2) * 255), 0, 255).astype(np.uint8)
        face = sprite.faces[0]
        A = p.A_local_sprite
        moved = FaceLabel(face.name, face.shape, transform_rbox(face.rbox, A), face.polygon_px @ A[:, :2].T + A[:, 2],
                          None, p.face_masks[0], face.area_px * scale**2)
        pasted = Sprite(sprite.object, sprite.kind, rgba, np.zeros(rgba.shape[:2], np.float32), (moved,),
                        sprite.distance_m, sprite.K, (0, 0))
        results.append(face_accuracy(pasted, face.name))
    return results


def run() -> list[Row]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-dataset-") as tmp:
        tmp = Path(tmp)
        meshes, backgrounds, what = _inputs(tmp)
        config = RenderConfig(meshes=meshes, backgrounds=backgrounds, out=tmp / "out", n=1, seed=7, workers=2,
                              cache_dir=tmp / "sprites")
        loads = [os.getloadavg()[0]]
        fresh, fresh_cpu = _timed_render(config.replace(n=FRESH, out=tmp / "fresh"))
        sprites = len(list((tmp / "sprites").rglob("*.sprite")))
        loads.append(os.getloadavg()[0])
        warm_rate, warm_start, warm_cpu = _rate(config, WARM, tmp / "warm")
        loads.append(os.getloadavg()[0])
        naive_rate, _, naive_cpu = _rate(config.replace(sprite_cache=False), NAIVE, tmp / "naive")
        loads.append(os.getloadavg()[0])
    setting = f"640x480 JPEG, 1-6 objects, defaults (distractors, realism), 2 workers, {what}"
    shared = f"load average {min(loads):.1f}-{max(loads):.1f} on {os.cpu_count()} cores during the run"
    sprite_ms = (fresh_cpu - FRESH * warm_cpu) / sprites * 1e3
    rows += [
        Row(f"images/s, fresh: {FRESH} images from an empty sprite cache", FRESH / fresh, "img/s",
            f"{setting}; target >= 60; the whole command; {shared}"),
        Row("CPU time per image, fresh", fresh_cpu / FRESH * 1e3, "ms",
            f"all processes; {2 * FRESH / fresh_cpu:.0f} img/s would fill 2 idle cores"),
        Row("sprites rendered by the fresh run, CPU time each", sprite_ms, "ms",
            f"{sprites} sprites (banks of every split and the distractors'): fresh CPU less {FRESH} warm images"),
        Row("images/s, sprite cache warm", warm_rate, "img/s",
            f"same settings; target >= 150; marginal over {WARM[1] - WARM[0]} images; {shared}"),
        Row("CPU time per image, sprite cache warm", warm_cpu * 1e3, "ms",
            f"all processes; {2 / warm_cpu:.0f} img/s would fill 2 idle cores"),
        Row("images/s, --sprite-cache off (naive: every object rendered)", naive_rate, "img/s",
            f"same settings, same run; marginal over {NAIVE[1] - NAIVE[0]} images"),
        Row("speed-up of the sprite cache", warm_rate / naive_rate, "x", "target >= 10x (wall clock)"),
        Row("CPU time per image, --sprite-cache off", naive_cpu * 1e3, "ms",
            f"ratio {naive_cpu / warm_cpu:.0f}x the warm pipeline"),
        Row("worker start-up + COCO assembly per run", warm_start, "s", "intercept of the warm runs"),
    ]
    for kind, dims in (("cylinder", {"radius": 0.04, "height": 0.1}), ("box", {"extents": [0.12, 0.08, 0.05]})):
        results = _pasted_accuracy(kind, dims, 40, np.random.default_rng([5, len(kind)]))
        centre = np.array([r.centre_error_px for r in results])
        size = np.abs(np.array([[r.major_error_px, r.minor_error_px] for r in results])).max(axis=1)
        iou = np.array([r.iou for r in results])
        rows += [
            Row(f"pasted {kind} top: centre error median", float(np.median(centre)), "px",
                f"p95 {np.percentile(centre, 95):.3f}, max {centre.max():.3f} px over {len(results)} sprites "
                "scaled 0.83-1.2x and moved by sub-pixel amounts (render-only figures: bench render)"),
            Row(f"pasted {kind} top: size error p95", float(np.percentile(size, 95)), "px", f"max {size.max():.3f} px"),
            Row(f"pasted {kind} top: IoU face pixels vs the compositor's face mask, min", float(iou.min()), "",
                f"median {np.median(iou):.4f}, p5 {np.percentile(iou, 5):.4f} (the mask visibility is counted on)"),
        ]
    return rows
