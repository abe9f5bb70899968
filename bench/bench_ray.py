"""Scale-out benchmark: images/s of ``--backend ray`` (a local two-CPU Ray instance) beside the local
two-process pool on the same dataset in the same run (640x480 JPEG, 1-6 objects, warm sprite cache),
and Ray's start-up cost. Both outputs are checked to be byte-identical."""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

from bench import Row
from synthgen.dataset import writer
from synthgen.dataset.backgrounds import demo_backgrounds
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.pipeline import ImageMaker
from synthgen.dataset.ray_backend import RayBackend

N_IMAGES = 200
CPUS = 2
VIEWPOINTS = 16


def _library(root: Path) -> Path:
    """Two synthetic objects, a can and a box, imported like scans."""
    import trimesh

    from synthgen.meshes.library import add

    library = root / "meshes"
    can = trimesh.creation.cylinder(radius=0.035, height=0.11, sections=96)
    box = trimesh.creation.box((0.14, 0.09, 0.05))
    for name, mesh in (("can", can), ("box", box)):
        mesh.export(root / f"{name}.obj")
        add(root / f"{name}.obj", name=name, library=library)
    return library


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run() -> list[Row]:
    import ray

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        demo_backgrounds(root / "backgrounds", n=8, size=(960, 720))
        base = RenderConfig(meshes=_library(root), backgrounds=root / "backgrounds", out=root / "unused",
                            n=N_IMAGES, seed=0, viewpoints=VIEWPOINTS, cache_dir=root / "sprites", workers=CPUS)
        maker = ImageMaker(base)  # warm the sprite cache: every bank entry rendered once, before timing
        for split, banks in maker.banks.items():
            for name, bank in banks.items():
                for entry in bank:
                    maker.sprite(name, entry)
            for name, entry in maker.distractor_banks[split]:
                maker.sprite(name, entry)

        command = "synthgen render (bench)"
        local_s = _timed(lambda: writer.render(base.replace(out=root / "local"), command=command))
        startup_s = _timed(lambda: (ray.init(address="local", num_cpus=CPUS, include_dashboard=False,
                                             logging_level=logging.ERROR, log_to_driver=False),
                                    ray.get(ray.remote(lambda: None).remote())))
        try:
            ray_s = _timed(lambda: writer.render(base.replace(out=root / "ray"), command=command,
                                                 backend=RayBackend()))
        finally:
            shutdown_s = _timed(ray.shutdown)
        assert _files(root / "ray") == _files(root / "local"), "the Ray backend wrote other bytes"

    same = f"{N_IMAGES} images, 640x480 jpg, 1-6 objects, warm cache"
    return [
        Row("local backend (2 processes)", N_IMAGES / local_s, "images/s", same),
        Row("ray backend (local Ray, 2 CPUs), after start-up", N_IMAGES / ray_s, "images/s",
            f"local backend: {N_IMAGES / local_s:.1f} images/s ({ray_s / local_s:.2f}x its time)"),
        Row("ray backend including start-up", N_IMAGES / (startup_s + ray_s), "images/s",
            f"{N_IMAGES} images: start-up is amortised over larger runs"),
        Row("ray start-up (ray.init + first task)", startup_s, "s", "paid once per render"),
        Row("ray shutdown", shutdown_s, "s", "paid once per render"),
    ]
