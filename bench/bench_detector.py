"""Detector benchmarks: FPS of both presets at their input sizes (forward alone, and the whole ``detect`` call
with letterbox, decoding and rotated NMS), NMS time for 2,000 candidates, and the mAP of the trained
cpu preset beside the classical baseline on a held-out split (another seed, other backgrounds); and the
training loss's ignore mask for one batch.

The held-out split needs the checkpoint ``make train`` leaves (runs/train/best.pt) and the mesh
library (meshes/); it is rendered once into runs/bench/heldout (resumed on later runs).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from bench import Row
from bench.untrained import untrained_model

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "runs" / "train" / "best.pt"
HELDOUT = ROOT / "runs" / "bench" / "heldout"


def _rate(fn, seconds: float = 3.0, warmup: int = 2) -> float:
    """Calls per second of ``fn`` over about ``seconds`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def _model_rows(threads: int) -> list[Row]:
    from detector.detect import Detector
    from detector.model import CLASS_NAMES

    torch.set_num_threads(threads)
    rows = []
    image = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    for preset in ("cpu", "paper"):
        model = untrained_model(preset).eval()
        size = model.config.img
        x = torch.rand(1, 3, size, size)
        with torch.inference_mode():
            fwd = _rate(lambda: model(x), seconds=3.0 if preset == "cpu" else 6.0, warmup=1)
        rows.append(Row(f"{preset} forward FPS @{size}, {threads} thread(s)", fwd, "img/s",
                        "target >= 30 for cpu on 2 cores" if preset == "cpu" else "paper preset, same run"))
        if preset == "cpu":
            det = Detector(model, CLASS_NAMES, torch.device("cpu"), conf=0.25)
            rows.append(Row(f"cpu detect() FPS @{size} (640x480 in, letterbox+NMS), {threads} thread(s)",
                            _rate(lambda: det.detect(image)), "img/s", "forward alone, row above"))
    return rows


def _nms_rows() -> list[Row]:
    from synthgen.geometry import rotated_nms

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    objects = np.column_stack([rng.uniform(30, 386, (40, 2)), rng.uniform(20, 80, 40), rng.uniform(10, 40, 40),
                               rng.uniform(-90, 90, 40)])
    boxes = objects[rng.integers(0, 40, 2000)] + rng.normal(0, 1, (2000, 5)) * [3, 3, 3, 2, 5]
    boxes[:, 2:4] = np.abs(boxes[:, 2:4]) + 1
    rb, scores = torch.from_numpy(boxes), torch.from_numpy(rng.random(2000))
    rows = []
    for shape in ("rectangle", "ellipse"):
        ms = 1000 / _rate(lambda: rotated_nms(rb, scores, 0.45, shape=shape), seconds=2.0)
        kept = len(rotated_nms(rb, scores, 0.45, shape=shape))
        rows.append(Row(f"rotated NMS, 2000 candidates ({shape}), 1 thread", ms, "ms",
                        f"target < 20 ms; {kept} kept of 40 true objects"))
    return rows


def _ignore_mask_rows() -> list[Row]:
    """The loss's ignore mask for one training batch of the cpu preset (8 images at 256x192, 3 labels each,
    placed near predicted boxes so that some overlap them), against the full IoU matrix per image."""
    from detector.loss import ignore_mask
    from detector.model import decode
    from synthgen.geometry import rbox_iou_matrix

    torch.set_num_threads(1)
    model = untrained_model("cpu")
    gen = torch.Generator().manual_seed(0)
    with torch.inference_mode():
        raw = model(torch.rand(8, 3, 192, 256, generator=gen))
    boxes = decode(raw, model.anchors, cell_margin=0.0)[0].reshape(8, -1, 5)
    picked = torch.randint(boxes.shape[1], (8, 3), generator=gen)
    labels = torch.cat([torch.arange(8).repeat_interleave(3)[:, None].float(), torch.ones(24, 1),
                        boxes[torch.arange(8)[:, None], picked].reshape(24, 5)
                        + torch.randn(24, 5, generator=gen) * torch.tensor([4.0, 4.0, 4.0, 4.0, 10.0])], dim=1)

    def per_image_matrix():
        return torch.stack([rbox_iou_matrix(boxes[b].double(), labels[labels[:, 0] == b, 2:7].double()).max(1).values
                            > 0.5 for b in range(8)])

    same = torch.equal(ignore_mask(raw, model.anchors, labels, 0.5, 0.0).reshape(8, -1), per_image_matrix())
    fast = 1e3 / _rate(lambda: ignore_mask(raw, model.anchors, labels, 0.5, 0.0))
    full = 1e3 / _rate(per_image_matrix)
    return [Row("loss ignore mask, one batch (8 images at 256x192, 24 labels), 1 thread", fast, "ms",
                f"{full:.1f} ms the full IoU matrix per image; same mask: {same}")]


def _heldout() -> Path | None:
    """Render (or resume) the held-out split: seed 1, backgrounds generated with another seed."""
    from click.testing import CliRunner

    from synthgen.cli import main

    meshes = ROOT / "meshes"
    if not any(p.is_dir() for p in meshes.iterdir()):
        return None
    runner = CliRunner()
    bg = HELDOUT.parent / "heldout_backgrounds"
    result = runner.invoke(main, ["backgrounds", "demo", "--out", str(bg), "--n", "8", "--seed", "1", "--if-empty"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(main, ["render", "--meshes", str(meshes), "--backgrounds", str(bg), "--out", str(HELDOUT),
                                  "-n", "60", "--seed", "1", "--split", "0:0:1"])
    assert result.exit_code == 0, result.output
    return HELDOUT


def _map_rows() -> list[Row]:
    from detector.evaluate import evaluate

    torch.set_num_threads(1)
    if not CHECKPOINT.is_file():
        return [Row("cpu vs classical mAP@0.5 on held-out split", float("nan"), "",
                    f"not measured: {CHECKPOINT.relative_to(ROOT)} missing (run `make train`)")]
    data = _heldout()
    if data is None:
        return [Row("cpu vs classical mAP@0.5 on held-out split", float("nan"), "",
                    "not measured: meshes/ is empty (run `make dataset`)")]
    out = ROOT / "runs" / "bench" / "eval"
    cpu = evaluate(CHECKPOINT, data, "test", out / "cpu", device="cpu")
    classical = evaluate("classical", data, "test", out / "classical")
    rows = []
    for key in ("mAP@0.5", "mAP@0.5:0.95"):
        rows.append(Row(f"cpu preset {key}, held-out (seed 1, new backgrounds)", cpu[key] or 0.0, "",
                        f"classical baseline: {classical[key] or 0.0:.3f}"))
    rows.append(Row("cpu preset centre error, held-out", cpu["centre_error_px"] or float("nan"), "px",
                    f"classical: {classical['centre_error_px'] or float('nan'):.2f} px"))
    rows.append(Row("cpu preset angle error (non-circular), held-out", cpu["angle_error_deg"] or float("nan"), "deg",
                    f"classical: {classical['angle_error_deg'] or float('nan'):.2f} deg"))
    return rows


def run() -> list[Row]:
    load = Row("machine load average (1 min) when the bench started", os.getloadavg()[0], "",
               "2 cores: above ~1 other work shares them and every rate below drops")
    return [load] + _model_rows(2) + _model_rows(1) + _nms_rows() + _ignore_mask_rows() + _map_rows()
