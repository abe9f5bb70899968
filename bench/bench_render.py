"""Render benchmark: seconds per sprite at 640x480 (OSMesa, 3x3 supersampling), cache hits, and the
label-accuracy distribution (marked top faces segmented in their renders, 640x480)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench import SHARED, Row
from synthgen.render.appearance import FIXED_APPEARANCE, sample_appearance
from synthgen.render.camera import make_camera
from synthgen.render.exactness import measure_label_accuracy
from synthgen.render.lighting import FIXED_LIGHTING, sample_lighting
from synthgen.render.sprites import SpriteCache
from synthgen.render.viewpoints import ViewSpec, fibonacci_viewpoints

YCB = SHARED / "ycb"
N_VIEWS = 24


def _library(root: Path) -> tuple[Path, str]:
    """A mesh library holding the YCB coffee can (a real scan) or, without the scans, a synthetic can."""
    from synthgen.meshes.library import add

    library = root / "meshes"
    scan = YCB / "MasterChefCan" / "textured_simple_reoriented.obj"
    if scan.is_file():
        add(scan, name="master_chef_can", library=library)
        return library, "YCB master chef can scan"
    import trimesh

    can = trimesh.creation.cylinder(radius=0.05, height=0.14, sections=128)
    can.export(root / "can.obj")
    add(root / "can.obj", name="master_chef_can", library=library)
    return library, "synthetic can (YCB scans absent)"


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run() -> list[Row]:
    rows = []
    camera = make_camera()
    spec = ViewSpec()
    with tempfile.TemporaryDirectory() as tmp:
        library, what = _library(Path(tmp))
        views = fibonacci_viewpoints(N_VIEWS, spec, np.random.default_rng(0))
        cache = SpriteCache(Path(tmp) / "sprites", library, camera)
        first = _timed(lambda: cache.get("master_chef_can", views[0], FIXED_LIGHTING, FIXED_APPEARANCE))
        fixed = [_timed(lambda v=v: cache.get("master_chef_can", v, FIXED_LIGHTING, FIXED_APPEARANCE))
                 for v in views[1:]]
        rng = np.random.default_rng(1)
        jitters = [(sample_lighting(rng), sample_appearance(rng)) for _ in views]
        jittered = [_timed(lambda v=v, j=j: cache.get("master_chef_can", v, *j)) for v, j in zip(views, jitters)]
        relit = [_timed(lambda v=v, j=j: cache.get("master_chef_can", v, sample_lighting(rng), j[1]))
                 for v, j in zip(views, jitters)]
        reread = SpriteCache(Path(tmp) / "sprites", library, camera)
        disk = [_timed(lambda v=v: reread.get("master_chef_can", v, FIXED_LIGHTING, FIXED_APPEARANCE)) for v in views]
        memory = [_timed(lambda v=v: reread.get("master_chef_can", v, FIXED_LIGHTING, FIXED_APPEARANCE))
                  for v in views]
        aliased = SpriteCache(Path(tmp) / "sprites", library, camera, supersample=1)
        aliased.get("master_chef_can", views[0], FIXED_LIGHTING, FIXED_APPEARANCE)
        plain = [_timed(lambda v=v: aliased.get("master_chef_can", v, FIXED_LIGHTING, FIXED_APPEARANCE))
                 for v in views[1:]]
        sizes = [reread.get("master_chef_can", v, FIXED_LIGHTING, FIXED_APPEARANCE).rgba.shape[:2] for v in views]
    mean_px = float(np.mean([h * w for h, w in sizes]))
    rows += [
        Row("first sprite of an object (load, crease split, render)", first, "s", what),
        Row("sprite, fixed appearance and lighting, 640x480 camera", float(np.median(fixed)), "s",
            f"median of {len(fixed)} views, 30-90 deg, 0.4-1.2 m; mean sprite {mean_px:.0f} px"),
        Row("sprite, fixed, no supersampling (aliased edges)", float(np.median(plain)), "s",
            "median, same views: the cost of 3x3 anti-aliasing is the ratio to the row above"),
        Row("sprite, new random appearance + lighting", float(np.median(jittered)), "s",
            "median; includes styling the mesh (hue, gloss, procedural texture) and its upload"),
        Row("sprite, known appearance, new random lighting", float(np.median(relit)), "s", "median"),
        Row("cache hit from disk", float(np.median(disk)) * 1e3, "ms", "median; vs a render above"),
        Row("cache hit from memory", float(np.median(memory)) * 1e6, "us", "median"),
    ]
    small = make_camera()
    for kind, dims in (("cylinder", {"radius": 0.04, "height": 0.1}), ("box", {"extents": [0.12, 0.08, 0.05]})):
        results = measure_label_accuracy(kind, dims, small, ViewSpec.parse("20:90", "0.4:1.2"), 60,
                                         np.random.default_rng([2, len(kind)]))
        centre = np.array([r.centre_error_px for r in results])
        size = np.abs(np.array([[r.major_error_px, r.minor_error_px] for r in results])).max(axis=1)
        iou = np.array([r.iou for r in results])
        rows += [
            Row(f"{kind} top: centre error median / p95", float(np.median(centre)), "px",
                f"p95 {np.percentile(centre, 95):.3f} px, max {centre.max():.3f} px over {len(results)} views"),
            Row(f"{kind} top: size error p95", float(np.percentile(size, 95)), "px",
                f"max {size.max():.3f} px (moment-matched axes vs label w, h)"),
            Row(f"{kind} top: IoU segmentation vs label, min", float(iou.min()), "",
                f"median {np.median(iou):.4f}, p5 {np.percentile(iou, 5):.4f}"),
        ]
    return rows
