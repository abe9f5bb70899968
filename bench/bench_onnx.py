"""ONNX Runtime against torch for the cpu preset at its input size: CPU time per ``detect()`` call (a 640x480
frame: letterbox, network, decoding, rotated NMS) with the same checkpoint, the two runtimes taking
turns frame by frame so that a machine shared with other work slows both alike; and the largest
difference of their raw outputs. CPU time (``time.process_time``) rather than wall time: on a shared
machine it moves less with the others' load, though spinning threads still inflate it under contention.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bench import Row
from bench.untrained import untrained_checkpoint
from detector.model import PRESETS

FRAMES = 40
SIZE = PRESETS["cpu"].img  # the cpu preset's input size


def _rows(weights: Path, threads: int) -> list[Row]:
    from detector.detect import load

    torch.set_num_threads(threads)
    runtimes = {"torch": load(weights, device="cpu", onnx=False), "onnxruntime": load(weights, device="cpu")}
    image = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    cpu = {name: [] for name in runtimes}
    with torch.inference_mode():
        for det in runtimes.values():
            det.detect(image)  # warm-up
        for _ in range(FRAMES):
            for name, det in runtimes.items():
                t0 = time.process_time()
                det.detect(image)
                cpu[name].append(time.process_time() - t0)
    ms = {name: 1000 * float(np.median(v)) for name, v in cpu.items()}
    return [Row(f"cpu detect() CPU time per frame @{SIZE}, {name}, {threads} thread(s)", ms[name], "ms",
                f"median of {FRAMES} frames, turns taken with onnxruntime" if name == "torch"
                else f"{ms['torch'] / ms[name]:.1f}x less than torch") for name in runtimes]


def run() -> list[Row]:
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return [Row("onnxruntime vs torch", float("nan"), "", "not measured: pip install -e '.[onnx]'")]
    from detector.detect import load
    from detector.onnx_model import export_onnx

    with tempfile.TemporaryDirectory() as tmp:
        weights = untrained_checkpoint(Path(tmp))  # nothing reaches NMS: the runtimes alone
        export_onnx(weights)
        x = torch.rand(1, 3, SIZE, SIZE)
        with torch.inference_mode():
            diff = (load(weights, "cpu").model(x) - load(weights, "cpu", onnx=False).model(x)).abs().max()
        rows = [Row("onnxruntime vs torch, largest raw output difference", float(diff), "", "float32, same input")]
        return rows + _rows(weights, 2) + _rows(weights, 1)
