"""Training speed on this machine's cores (issue 12, item 7): training images/s of the cpu preset at its
defaults, run four ways on a 640x480 dataset of the demo objects --

* one process with one torch thread (``--processes 1``),
* one process with every core's thread (``--processes 1``),
* ``--processes 2``: two processes with one thread each, sharing each batch (DDP, gloo; what ``torchrun
  --nproc_per_node 2`` starts too),
* one process with one thread and one data-loading process (``--processes 1 --workers 1``);

and ``--processes 2`` once more in fp32 (``--no-mixed-precision``), against the default's half precision
where the CPU computes bf16 natively (AVX512-BF16 or AMX), and once at batch 8 (the default until batch 16).

Each run trains :data:`EPOCHS` epochs of :data:`IMAGES` images with no validation split, so an epoch's
seconds in ``log.csv`` are training alone; the rate is the images of the later epochs over their seconds
(the first epoch also sets up kernels and caches). The machine may be shared: the load average is
reported beside the rates.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from bench import Row

IMAGES = 320  # batch 16: 20 steps an epoch
EPOCHS = 3


def _dataset(out: Path) -> Path:
    """A 640x480 paste-mode set of the demo objects, every image in the train split."""
    from synthgen.dataset.backgrounds import demo_backgrounds
    from synthgen.dataset.config import RenderConfig
    from synthgen.dataset.writer import render
    from synthgen.meshes.demo import demo

    meshes, backgrounds = out / "meshes", out / "backgrounds"
    demo(meshes)
    demo_backgrounds(backgrounds, n=8, seed=3)
    render(RenderConfig(meshes=meshes, backgrounds=backgrounds, out=out / "data", n=IMAGES, seed=3, workers=2,
                        split=(1.0, 0.0, 0.0)))
    return out / "data"


def _rate(data: Path, out: Path, threads: int, processes: int, workers: int = 0, *flags: str) -> float:
    """Training images/s of the later epochs of ``synthgen train --epochs EPOCHS`` run this way."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "SYNTHGEN_QUIET": "1"}
    subprocess.run([sys.executable, "-m", "synthgen", "train", "--data", str(data), "--out", str(out), "--epochs",
                    str(EPOCHS), "--device", "cpu", "--workers", str(workers), "--processes", str(processes), *flags],
                   env=env, check=True, capture_output=True)
    with open(out / "log.csv") as f:
        seconds = [float(row["seconds"]) for row in csv.DictReader(f)][1:]
    return IMAGES * len(seconds) / sum(seconds)


def run() -> list[Row]:
    from detector.detect import load_checkpoint

    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        tmp = Path(tmp)
        data = _dataset(tmp)
        loads = [os.getloadavg()[0]]
        one = _rate(data, tmp / "one", 1, 1)
        loads.append(os.getloadavg()[0])
        threads = _rate(data, tmp / "threads", cores, 1)
        loads.append(os.getloadavg()[0])
        ddp = _rate(data, tmp / "ddp", 1, 2)
        loads.append(os.getloadavg()[0])
        loader = _rate(data, tmp / "loader", 1, 1, workers=1)
        loads.append(os.getloadavg()[0])
        fp32 = _rate(data, tmp / "fp32", 1, 2, 0, "--no-mixed-precision")
        loads.append(os.getloadavg()[0])
        batch8 = _rate(data, tmp / "batch8", 1, 2, 0, "--batch", "8")
        loads.append(os.getloadavg()[0])
        precision = load_checkpoint(tmp / "ddp" / "last.pt")["args"]["precision"]
    setting = f"cpu preset defaults, 640x480 demo set, batch 16; load average {min(loads):.1f}-{max(loads):.1f}"
    return [
        Row("training images/s, one process, one thread", one, "img/s", setting),
        Row(f"training images/s, one process, {cores} threads", threads, "img/s", f"{threads / one:.2f}x one thread"),
        Row("training images/s, 2 processes x 1 thread (--processes 2: DDP, gloo)", ddp, "img/s",
            f"{ddp / threads:.2f}x one process with {cores} threads"),
        Row("training images/s, one process x 1 thread, one data-loading process (--workers 1)", loader, "img/s",
            f"{loader / one:.2f}x the same without it (first row)"),
        Row("training images/s, 2 processes x 1 thread, fp32 (--no-mixed-precision)", fp32, "img/s",
            f"the default (the network in {precision}): {ddp / fp32:.2f}x"),
        Row("training images/s, 2 processes x 1 thread, batch 8", batch8, "img/s",
            f"the default batch of 16: {ddp / batch8:.2f}x"),
    ]
