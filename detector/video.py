"""``synthgen detect`` on a video file or a camera: detect and track every frame, draw, encode, log.

Writes ``OUT/NAME.mp4`` (the frames drawn as in the paper's Fig. 1, each object with its track id) and
``OUT/NAME.json`` (per frame: its time and the tracked detections, smoothed and as detected; at the end
the frame count and the frames per second reached). ``NAME`` is the file's stem, or ``cameraN``.

Four stages overlap on the cores: a reader thread decodes frames, a pool of detection threads runs the
network on consecutive frames at once, the caller's thread tracks them in frame order
(:class:`~detector.tracking.Tracker`), a writer thread draws and encodes (OpenCV and torch release the GIL
while they work). A file is read frame by frame, none skipped; a camera is live, so the reader keeps only
the newest frame and counts those the detector was too slow for. The network runs on the rectangular
letterbox (:func:`detector.detect.rect_letterbox`), by onnxruntime when the checkpoint has an up-to-date
export (``synthgen export-model W.pt --onnx``; measured once on 2026-12-15 on the 2-core shared dev machine,
not a bench figure: onnxruntime 23 against torch 29 ms of CPU per 416x320 frame). Why frames in parallel,
each with one torch thread on 2 cores, rather than one frame on 2 threads: OpenMP's threads spin while they
wait for each other, and when the reader and writer (or any other work) take a core from them a frame costs
about ten times as long -- measured once on 2026-12-15 on that machine, not a bench figure: 3.3 FPS with 2
torch threads against 33 FPS with 1 (``bench/bench_video.py`` prints the 1-thread and default rows). A
camera runs until it stops delivering, ``--max-frames``, or Ctrl-C, and its recording is kept; a file's
outputs appear only once it is done (atomic writes), so a failed or interrupted run leaves nothing partial.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from detector.detect import Detection, draw, load, torch_threads
from detector.tracking import TrackedDetection, Tracker
from synthgen import atomic
from synthgen.c_output import c_output_silenced
from synthgen.errors import UserError, output_folder
from synthgen.progress import progress

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")
FOURCC = "mp4v"
CAMERA_FPS = 30.0  # recorded rate when a camera does not report one
MAX_WORKERS = 4  # frames detected at once; beyond a few, torch's threads within a frame serve better
_END = object()


def is_video_source(source: str | Path) -> bool:
    """A camera index ("0") or a file with a video suffix."""
    return str(source).isdigit() or Path(source).suffix.lower() in VIDEO_SUFFIXES


@dataclass(frozen=True)
class VideoResult:
    """What a video run wrote and how fast it went (``fps``: frames processed per wall-clock second)."""

    mp4: Path
    json: Path
    frames: int
    seconds: float
    fps: float
    dropped: int
    tracks: int


def open_source(source: str | Path) -> tuple[cv2.VideoCapture, str, bool]:
    """(capture, output name, is a camera) for a camera index or a video file; UserError if unreadable."""
    if str(source).isdigit():
        index = int(str(source))
        with c_output_silenced():  # OpenCV warns on stderr for every back-end that cannot open it
            capture = cv2.VideoCapture(index)
        if not capture.isOpened():
            raise UserError(f"camera {index} cannot be opened: no such device or it is busy; "
                            "list the cameras with `ls /dev/video*` and pass another index")
        return capture, f"camera{index}", True
    path = Path(source)
    if not path.is_file():
        raise UserError(f"{path}: no such video file; pass a video, an image, a folder of images or a camera index")
    with c_output_silenced():  # FFmpeg prints its own complaint before OpenCV gives up
        capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise UserError(f"cannot open video {path}: OpenCV's FFmpeg cannot read its container or codec; "
                        "convert it, e.g. `ffmpeg -i IN -c:v libx264 OUT.mp4`")
    return capture, path.stem, False


class _Reader(threading.Thread):
    """Decodes frames into a queue: every frame of a file; only the newest of a live camera."""

    def __init__(self, capture: cv2.VideoCapture, live: bool, first: np.ndarray, max_frames: int | None):
        super().__init__(daemon=True)
        self.capture, self.live, self.max_frames = capture, live, max_frames
        self.frames: queue.Queue = queue.Queue(maxsize=1 if live else 8)
        self.stop = threading.Event()
        self.dropped = 0
        self.frames.put((0, time.perf_counter(), first))

    def run(self) -> None:
        index = 1
        while not self.stop.is_set() and (self.max_frames is None or index < self.max_frames):
            ok, frame = self.capture.read()
            if not ok:
                break
            item = (index, time.perf_counter(), frame)
            index += 1
            if self.live:
                try:
                    self.frames.get_nowait()  # the detector has not taken the last one: it is stale
                    self.dropped += 1
                except queue.Empty:
                    pass
                self.frames.put(item)
            else:
                while not self.stop.is_set():
                    try:
                        self.frames.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
        self.frames.put(_END)


class _Writer(threading.Thread):
    """Draws each frame's tracked detections and encodes it; remembers the first error."""

    def __init__(self, writer: cv2.VideoWriter):
        super().__init__(daemon=True)
        self.writer, self.items, self.error = writer, queue.Queue(maxsize=8), None

    def run(self) -> None:
        while (item := self.items.get()) is not _END:
            if self.error is None:
                try:
                    self.writer.write(draw_tracked(*item))
                except Exception as exc:  # noqa: BLE001 - re-raised in the caller's thread
                    self.error = exc


def draw_tracked(frame: np.ndarray, tracked: list[TrackedDetection]) -> np.ndarray:
    """The frame with each smoothed face drawn (:func:`detector.detect.draw`) and its track id above the score."""
    out = draw(frame, [Detection(t.shape, t.rbox, t.score) for t in tracked])
    for t in tracked:
        cv2.putText(out, f"#{t.track_id}", (int(t.rbox[0]) - 14, int(t.rbox[1]) - 9), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def detect_video(source: str | Path, weights: str | Path, out: str | Path = "runs/detect", conf: float = 0.25,
                 device: str = "auto", max_frames: int | None = None, tracker: Tracker | None = None,
                 workers: int | None = None, threads: int | None = None) -> VideoResult:
    """Detect and track in every frame of a video file (or a camera's stream); write OUT/NAME.mp4 and .json.

    ``workers`` frames are detected at once (default: one per usable core, at most ``MAX_WORKERS``), each
    with ``threads`` torch threads (default: the cores shared out among the workers); see the module docstring.
    """
    if max_frames is not None and max_frames < 1:
        raise UserError(f"--max-frames {max_frames}: must be at least 1")
    if not 0.0 <= conf <= 1.0:
        raise UserError(f"--conf {conf:g} is a score threshold and must lie in [0, 1], e.g. 0.25")
    out = output_folder(out)
    capture, name, live = open_source(source)
    try:
        cores = len(os.sched_getaffinity(0))
        workers = workers or min(cores, MAX_WORKERS)
        with torch_threads(threads or max(1, cores // workers)):  # before load: an ONNX session takes it too
            detector = load(weights, device, conf=conf, rect=True)
            ok, first = capture.read()
            if not ok:
                raise UserError(f"{source}: no frame could be read (an empty or damaged video, or a camera "
                                "without a picture); check it plays, e.g. with `ffprobe`")
            fps_in = capture.get(cv2.CAP_PROP_FPS)
            fps_in = float(fps_in) if fps_in and 1.0 <= fps_in <= 1000.0 else CAMERA_FPS
            total = None if live else int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or None
            if total is not None and max_frames is not None:
                total = min(total, max_frames)
            out = Path(out)
            with atomic.atomic_path(out / f"{name}.mp4") as tmp:
                h, w = first.shape[:2]
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*FOURCC), fps_in, (w, h))
                if not writer.isOpened():
                    raise UserError(f"cannot write {out / name}.mp4: OpenCV has no {FOURCC} encoder here; "
                                    "install an opencv-python build with FFmpeg")
                records, result = _run(detector, capture, live, first, max_frames, writer, tracker or Tracker(),
                                       fps_in, total, name, workers)
                writer.release()
        json_path = out / f"{name}.json"
        atomic.write_json(json_path, {
            "source": str(source), "weights": str(weights), "width": w, "height": h, "source_fps": fps_in,
            "summary": {"frames": result["frames"], "seconds": round(result["seconds"], 3),
                        "fps": round(result["fps"], 2), "dropped_frames": result["dropped"],
                        "tracks": result["tracks"]},
            "frames": records}, indent=None)
    finally:
        capture.release()
    return VideoResult(out / f"{name}.mp4", json_path, result["frames"], result["seconds"], result["fps"],
                       result["dropped"], result["tracks"])


def _run(detector, capture, live, first, max_frames, writer, tracker, fps_in, total, name, workers):
    """The reader -> detect (``workers`` frames at once) -> track, in frame order -> writer loop;
    (per-frame records, summary numbers)."""
    reader, drawer = _Reader(capture, live, first, max_frames), _Writer(writer)
    reader.start()
    drawer.start()
    pool = ThreadPoolExecutor(workers, thread_name_prefix="detect")
    pending: deque = deque()
    records, t0 = [], time.perf_counter()
    bar = progress(total=total, desc=f"detect {name}", unit="frame")

    def finish_oldest() -> None:
        index, captured, frame, found = pending.popleft()
        tracked = tracker.update(found.result())
        drawer.items.put((frame, tracked))
        if drawer.error is not None:
            raise drawer.error
        time_s = (captured - t0) if live else index / fps_in
        records.append({"frame": index, "time_s": round(time_s, 4), "detections": [t.to_json() for t in tracked]})
        bar.update(1)
        if len(records) % 10 == 0:
            bar.set_postfix(fps=f"{len(records) / (time.perf_counter() - t0):.1f}", objects=len(tracked),
                            refresh=False)

    try:
        while (item := reader.frames.get()) is not _END:
            pending.append((*item, pool.submit(detector.detect, item[2])))
            if len(pending) > workers:
                finish_oldest()
        while pending:
            finish_oldest()
    except KeyboardInterrupt:
        if not live:
            raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        reader.stop.set()
        while reader.is_alive():  # unblock a reader waiting on a full queue
            try:
                reader.frames.get(timeout=0.1)
            except queue.Empty:
                pass
        drawer.items.put(_END)
        drawer.join()
        bar.close()
    if drawer.error is not None:
        raise drawer.error
    seconds = time.perf_counter() - t0
    return records, {"frames": len(records), "seconds": seconds, "fps": len(records) / max(seconds, 1e-9),
                     "dropped": reader.dropped, "tracks": tracker.next_id - 1}
