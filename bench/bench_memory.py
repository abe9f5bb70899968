"""Memory benchmark: peak resident memory of each render worker, for a library of real textured scans
(the ten YCB cans and boxes of ``../shared/data/ycb-textured``, 16k faces and a 1024^2 texture each) on the
real backgrounds, against the promised per-worker budget and against the demo library in the same run;
and the CPU time of one sprite of a textured scan with the GL context keyed once (the fix) against
PyOpenGL's per-call key (a shader program compiled every frame), in the same run.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench import SHARED, Row, add_textured_scans
from synthgen.dataset.config import RenderConfig
from synthgen.memory import WORKER_BUDGET_BYTES

IMAGES = 600

_SPRITE_TIMER = """
import sys, time, numpy as np
import synthgen.gl, OpenGL.contextdata
if sys.argv[2] == "per-call":
    OpenGL.contextdata.getContext = synthgen.gl._current_context  # PyOpenGL's own key: a new one each call
from synthgen.meshes import load_library
from synthgen.render.appearance import sample_appearance
from synthgen.render.camera import make_camera
from synthgen.render.lighting import sample_lighting
from synthgen.render.renderer import load_asset
from synthgen.render.sprites import render_sprite
from synthgen.render.viewpoints import ViewSpec, fibonacci_viewpoints
entry = load_library(sys.argv[1])[0]
asset, rng = load_asset(entry), np.random.default_rng(0)
cpu = []
for viewpoint in fibonacci_viewpoints(30, ViewSpec.parse("30:90", "0.4:1.2", "-180:180"), rng):
    t = time.process_time()
    render_sprite(asset, entry.primitive, make_camera(), viewpoint, sample_lighting(rng), sample_appearance(rng))
    cpu.append(time.process_time() - t)
print("median sprite CPU s:", np.median(cpu[5:]), flush=True)
"""
_SPRITE_MARK = "median sprite CPU s:"  # PyOpenGL may print more on stdout as the interpreter shuts down


def _children_rss_mb(pid: int) -> dict[int, float]:
    """Resident MB of each child process of ``pid`` (the render workers)."""
    found = {}
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":", 1) for line in status.read_text().splitlines() if ":" in line)
        except OSError:
            continue
        if int(fields.get("PPid", "0")) == pid and "VmRSS" in fields:
            found[int(status.parent.name)] = int(fields["VmRSS"].split()[0]) / 1024.0
    return found


def _peak_worker_mb(config: RenderConfig) -> tuple[float, float]:
    """(peak resident MB of any worker, wall s) of ``synthgen render`` on ``config``, sampled every 0.2 s."""
    import os

    command = [str(Path(sys.executable).parent / "synthgen"), "render", "--meshes", str(config.meshes),
               "--backgrounds", str(config.backgrounds), "--out", str(config.out), "-n", str(config.n),
               "--seed", "7", "--workers", "2", "--cache-dir", str(config.cache_dir)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(command, env=dict(os.environ, SYNTHGEN_QUIET="1"), stdout=subprocess.DEVNULL)
    peak = 0.0
    stop = threading.Event()

    def sample():
        nonlocal peak
        while not stop.is_set():
            peak = max([peak, *_children_rss_mb(proc.pid).values()])
            time.sleep(0.2)

    sampler = threading.Thread(target=sample)
    sampler.start()
    proc.wait()
    stop.set()
    sampler.join()
    if proc.returncode != 0:
        raise RuntimeError(f"render failed with exit code {proc.returncode}")
    return peak, time.perf_counter() - t0


def _sprite_cpu_ms(library: Path, key: str) -> float:
    out = subprocess.run([sys.executable, "-c", _SPRITE_TIMER, str(library), key], check=True,
                         capture_output=True, text=True).stdout
    (figure,) = [line for line in out.splitlines() if line.startswith(_SPRITE_MARK)]
    return float(figure.removeprefix(_SPRITE_MARK)) * 1e3


def run() -> list[Row]:
    if not (SHARED / "ycb-textured").is_dir() or not (SHARED / "backgrounds-real").is_dir():
        print(f"bench memory: skipped, {SHARED}/ycb-textured or backgrounds-real is absent", file=sys.stderr)
        return []
    from synthgen.dataset.backgrounds import import_backgrounds
    from synthgen.meshes.demo import demo

    budget = WORKER_BUDGET_BYTES / 2**20
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
        tmp = Path(tmp)
        scans, demo_library = tmp / "scans", tmp / "demo"
        add_textured_scans(scans)
        demo(demo_library)
        backgrounds = tmp / "backgrounds"
        import_backgrounds(SHARED / "backgrounds-real", backgrounds)
        config = RenderConfig(meshes=scans, backgrounds=backgrounds, out=tmp / "a", n=IMAGES, seed=7,
                              cache_dir=tmp / "sprites")
        scan_peak, scan_s = _peak_worker_mb(config)
        demo_peak, demo_s = _peak_worker_mb(config.replace(meshes=demo_library, out=tmp / "b"))
        one_scan = tmp / "one"
        one_scan.mkdir()
        (scans / "cracker_box").rename(one_scan / "cracker_box")
        fixed, per_call = _sprite_cpu_ms(one_scan, "stable"), _sprite_cpu_ms(one_scan, "per-call")
    setting = f"{IMAGES} images 640x480, 2 workers, empty sprite cache, 18 real backgrounds"
    return [
        Row("peak resident memory of a render worker, 10 textured YCB scans", scan_peak, "MB",
            f"budget {budget:.0f} MB; {setting}; {IMAGES / scan_s:.1f} img/s"),
        Row("peak resident memory of a render worker, 14 demo objects", demo_peak, "MB",
            f"same settings, same run; {IMAGES / demo_s:.1f} img/s"),
        Row("CPU time of one sprite of a textured scan (cracker box, 3x3 supersampled)", fixed, "ms",
            f"{per_call:.0f} ms with PyOpenGL's per-call context key (shaders compiled every frame), same run"),
    ]
