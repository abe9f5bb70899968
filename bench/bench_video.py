"""Video detection speed: ``synthgen detect CLIP.mp4`` with the cpu preset on a 640x480 clip, end to end
(decode, letterbox, network, NMS, tracker, drawing, mp4v encoding), and where a frame's time goes.

The issue asks for >= 25 FPS on 2 cores. The clip is 150 frames of eight drawn cans and boxes sliding
over a blurred background, written with cv2.VideoWriter. The network is runs/train/best.pt when
``make train`` has left one, else the cpu preset with random weights (then it finds nothing, so NMS,
tracker and drawing cost nothing in the end-to-end row; their rows below measure them with 10 objects).
End to end it runs as ``synthgen detect`` does (``BENCH_WORKERS`` frames at once if set), then one frame
at a time with one torch thread; the rows for the parts run on one thread.
Run it pinned to two cores for the target's figure: ``taskset -c 0,1 python -m bench video``; on a shared machine the wall-clock rows drop with the load.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from bench import Row
from bench.untrained import untrained_checkpoint

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "runs" / "train" / "best.pt"
WIDTH, HEIGHT, FRAMES = 640, 480, 150


def write_clip(path: Path, n: int = FRAMES, seed: int = 0) -> None:
    """A 640x480 mp4v clip of eight ellipses and rectangles sliding over a smooth background."""
    rng = np.random.default_rng(seed)
    background = np.clip(110 + cv2.GaussianBlur(rng.normal(0, 30, (HEIGHT, WIDTH, 3)), (0, 0), 6), 0, 255)
    shapes = [(k % 2, rng.uniform([80, 80], [WIDTH - 80, HEIGHT - 80]), rng.uniform(40, 90), rng.uniform(0.5, 0.9),
               rng.uniform(-90, 90), rng.uniform(-2, 2, 2), tuple(int(c) for c in rng.integers(0, 255, 3)))
              for k in range(8)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (WIDTH, HEIGHT))
    for i in range(n):
        frame = background.astype(np.uint8)
        for is_box, centre, w, ratio, angle, velocity, colour in shapes:
            c = tuple(float(v) for v in centre + i * velocity)
            if is_box:
                box = cv2.boxPoints((c, (w, w * ratio), angle))
                cv2.fillPoly(frame, [np.round(box).astype(np.int32)], colour, cv2.LINE_AA)
            else:
                cv2.ellipse(frame, (c, (w, w * ratio), angle), colour, -1, cv2.LINE_AA)
        writer.write(frame)
    writer.release()


def _weights() -> tuple[str, str]:
    if CHECKPOINT.is_file():
        return str(CHECKPOINT), "trained checkpoint runs/train/best.pt"
    return (str(untrained_checkpoint(Path(tempfile.mkdtemp()))),
            "random weights (no runs/train/best.pt): no detections to draw or track")


def _ms(fn, n: int = 30) -> tuple[float, float]:
    """(wall ms, process CPU ms) per call of ``fn`` over ``n`` calls after two warm-up calls."""
    for _ in range(2):
        fn()
    w, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - w) / n * 1000, (time.process_time() - c) / n * 1000


def run() -> list[Row]:
    from detector.detect import Detection, load, postprocess, rect_letterbox
    from detector.tracking import Tracker
    from detector.video import detect_video, draw_tracked

    cores = len(os.sched_getaffinity(0))
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp())
    clip = tmp / "clip.mp4"
    write_clip(clip)
    weights, source = _weights()
    os.environ["SYNTHGEN_QUIET"] = "1"
    rows = [Row("machine load average (1 min) when the video bench started", os.getloadavg()[0], "",
                f"{cores} core(s) usable by this process; above ~{cores - 1} other work shares them")]
    workers = int(os.environ.get("BENCH_WORKERS", 0)) or None  # None: as `synthgen detect` chooses
    for label, kw in (("as synthgen detect runs it", {"workers": workers}), ("one frame at a time, 1 thread",
                                                                                {"workers": 1, "threads": 1})):
        cpu0 = time.process_time()
        result = detect_video(clip, weights, tmp / "out", device="cpu", **kw)
        cpu_per_frame = (time.process_time() - cpu0) / result.frames * 1000
        rows.append(Row(f"detect 640x480 mp4 end to end, cpu preset, {label}", result.fps, "FPS",
                        f"target >= 25 on 2 cores; {result.frames} frames; {source}"))
        rows.append(Row("  process CPU time per frame, end to end", cpu_per_frame, "ms",
                        f"all threads; {cores} free cores give at most {1000 * cores / cpu_per_frame:.0f} FPS"))
    torch.set_num_threads(1)

    detector = load(weights, "cpu", rect=True)
    square = load(weights, "cpu")
    capture = cv2.VideoCapture(str(clip))
    frame = capture.read()[1]
    rows.append(Row("  decode one frame (FFmpeg mpeg4)", _ms(capture.read)[0], "ms", "wall"))
    canvas, _ = rect_letterbox(frame, detector.size)
    x = torch.from_numpy(np.ascontiguousarray(canvas.transpose(2, 0, 1)))[None].float() / 255
    with torch.inference_mode():
        wall, cpu = _ms(lambda: detector.model(x))
        raw = detector.model(x)
    rows.append(Row(f"  network forward {canvas.shape[1]}x{canvas.shape[0]} (rectangular letterbox)", wall, "ms",
                    f"{cpu:.1f} ms CPU"))
    xs = torch.rand(1, 3, square.size, square.size)
    with torch.inference_mode():
        wall_sq, cpu_sq = _ms(lambda: square.model(xs))
    rows.append(Row(f"  network forward {square.size}x{square.size} (square letterbox)", wall_sq, "ms",
                    f"{cpu_sq:.1f} ms CPU"))
    rows.append(Row("  detect() on one frame: letterbox, forward, decode, NMS, map back", _ms(lambda: detector.detect(frame))[0],
                    "ms", "wall"))
    rng = np.random.default_rng(0)
    objects = [Detection("ellipse" if k % 2 else "rectangle",
                         np.array([*rng.uniform(50, 400, 2), 70.0, 40.0, rng.uniform(-90, 90)]), 0.9) for k in range(10)]
    tracker = Tracker()
    jitter = lambda: [Detection(d.shape, d.rbox + rng.normal(0, 1, 5), d.score) for d in objects]  # noqa: E731
    rows.append(Row("  tracker update, 10 objects", _ms(lambda: tracker.update(jitter()))[0], "ms", "wall"))
    tracked = tracker.update(objects)
    rows.append(Row("  draw 10 tracked objects", _ms(lambda: draw_tracked(frame, tracked))[0], "ms", "wall"))
    writer = cv2.VideoWriter(str(tmp / "enc.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (WIDTH, HEIGHT))
    rows.append(Row("  encode one frame (mp4v)", _ms(lambda: writer.write(frame))[0], "ms", "wall"))
    writer.release()
    raw_nms = _ms(lambda: postprocess(raw, detector.model.anchors, detector.model.config.cell_margin,
                                      detector.class_names, 0.25, 0.45))[0]
    rows.append(Row("  postprocess (decode + rotated NMS) alone", raw_nms, "ms", "wall"))
    return rows
