"""Detection on video: the online tracker (ids, 10-frame median), the rectangular letterbox, and
``synthgen detect VIDEO`` end to end with the classical detector on a clip written by cv2.VideoWriter."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from detector.data import prepare
from detector.detect import Detection, rect_letterbox
from detector.tracking import Tracker
from detector.video import _END, FOURCC, _Reader
from synthgen.cli import main
from synthgen.geometry import angle_diff_deg
from synthgen.pictures import SHAPE_COLOURS_BGR
from test_detector import draw_shape


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_tracker_keeps_ids_and_smooths_jitter_by_the_median_of_the_last_10():
    rng = np.random.default_rng(0)
    truth = {"ellipse": np.array([100.0, 80.0, 60.0, 40.0, 20.0]), "rectangle": np.array([220.0, 90.0, 70.0, 30.0, -40.0])}
    tracker, raw, ids = Tracker(), {s: [] for s in truth}, {s: set() for s in truth}
    for frame in range(25):
        dets = [Detection(s, r + rng.normal(0, 1.0, 5) * [1, 1, 1, 1, 2], 0.9) for s, r in truth.items()]
        rng.shuffle(dets)
        out = tracker.update(dets)
        assert len(out) == 2
        for t in out:
            raw[t.shape].append(t.detected_rbox)
            ids[t.shape].add(t.track_id)
            window = np.array(raw[t.shape][-10:])
            np.testing.assert_allclose(t.rbox[:4], np.median(window[:, :4], axis=0), atol=1e-9)
    assert ids == {"ellipse": {1}, "rectangle": {2}} or ids == {"ellipse": {2}, "rectangle": {1}}
    for shape, r in truth.items():  # the median of 10 is steadier than one detection
        errors = np.abs(np.array(raw[shape])[:, 0] - r[0])
        assert abs(out[0 if out[0].shape == shape else 1].rbox[0] - r[0]) < 1.0 and errors.max() > 1.0


def test_tracker_median_angle_crosses_the_wrap_and_a_moved_object_is_followed_at_once():
    tracker = Tracker()
    for k in range(10):  # a rectangle whose detected angle flickers across the -90/90 boundary
        out = tracker.update([Detection("rectangle", np.array([50.0, 50.0, 40.0, 20.0, 88.0 if k % 2 else -88.0]),
                                        0.8)])
    assert abs(angle_diff_deg(out[0].rbox[4], 90.0)) <= 2.0  # not 0, the plain mean of 88 and -88
    moved = tracker.update([Detection("rectangle", np.array([62.0, 50.0, 40.0, 20.0, 89.0]), 0.8)])
    assert moved[0].track_id == out[0].track_id  # slid 12 px: still the same object ...
    np.testing.assert_allclose(moved[0].rbox[:2], [62.0, 50.0])  # ... and the median starts again where it is


def test_tracker_ends_a_track_after_max_age_missed_frames():
    tracker = Tracker(max_age=3)
    can = Detection("ellipse", np.array([40.0, 40.0, 30.0, 20.0, 0.0]), 0.9)
    first = tracker.update([can])[0].track_id
    tracker.update([])
    tracker.update([])
    assert tracker.update([can])[0].track_id == first  # missed twice: kept
    for _ in range(3):
        tracker.update([])
    assert tracker.update([can])[0].track_id != first  # missed three times: a new object
    box = Detection("rectangle", can.rbox, 0.9)
    assert len({t.track_id for t in tracker.update([can, box])}) == 2  # shapes never share a track


@pytest.mark.parametrize("shape,limit", [("rectangle", 2 / 3), ("ellipse", 0.553)])
def test_tracker_follows_a_move_up_to_min_iou_and_no_further(shape, limit):
    # Equal boxes shifted d along their shorter side h fall to IoU 0.2 (min_iou) at d = limit * h.
    first = np.array([100.0, 100.0, 80.0, 40.0, 0.0])
    for frac, same in ((limit - 0.02, True), (limit + 0.02, False)):
        tracker = Tracker()
        a = tracker.update([Detection(shape, first, 0.9)])[0].track_id
        b = tracker.update([Detection(shape, first + [0, frac * 40.0, 0, 0, 0], 0.9)])[0].track_id
        assert (a == b) == same, (frac, a, b)


def test_rect_letterbox_scales_and_centres_like_the_square_one():
    image = np.random.default_rng(1).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    rect, A = rect_letterbox(image, 416)
    square, _, A_sq = prepare(image, np.zeros((0, 6)), 416)
    assert rect.shape == (320, 416, 3)
    np.testing.assert_allclose(A[:, :2], A_sq[:, :2])
    dy = A_sq[1, 2] - A[1, 2]
    assert dy == 48 and A[0, 2] == A_sq[0, 2]
    np.testing.assert_array_equal(rect[10:310], square[58:358])  # the same pixels, 48 rows higher


def _write_clip(path, frames, fps=10.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*FOURCC), fps, frames[0].shape[1::-1])
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()


def _moving_shapes(n=20):
    """Frames of a static background with a still rectangle and an ellipse sliding 3 px a frame."""
    rng = np.random.default_rng(2)
    background = np.clip(120 + cv2.GaussianBlur(rng.normal(0, 12, (240, 320, 3)), (0, 0), 3), 0, 255).astype(np.uint8)
    box = np.array([230.0, 150.0, 80.0, 44.0, 25.0])
    frames, cans = [], []
    for k in range(n):
        can = np.array([60.0 + 3 * k, 90.0, 64.0, 40.0, -10.0])
        f = background.copy()
        draw_shape(f, "rectangle", box, (20, 40, 60))
        draw_shape(f, "ellipse", can, (235, 240, 245))
        frames.append(cv2.GaussianBlur(f, (0, 0), 0.8))
        cans.append(can)
    return frames, box, np.array(cans)


def test_video_is_detected_tracked_and_written(tmp_path):
    frames, box, cans = _moving_shapes()
    _write_clip(tmp_path / "clip.mp4", frames)
    result = _cli("detect", tmp_path / "clip.mp4", "--weights", "classical", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "20 frames at" in result.stdout and "FPS" in result.stdout
    log = json.loads((tmp_path / "out" / "clip.json").read_text())
    assert [f["frame"] for f in log["frames"]] == list(range(20))
    assert log["summary"]["frames"] == 20 and log["summary"]["fps"] > 0 and log["source_fps"] == 10.0
    np.testing.assert_allclose([f["time_s"] for f in log["frames"]], np.arange(20) / 10.0)
    ids = {"ellipse": set(), "rectangle": set()}
    for f, can in zip(log["frames"], cans):
        for shape, true in (("ellipse", can), ("rectangle", box)):
            near = [d for d in f["detections"] if d["shape"] == shape
                    and np.hypot(*(np.array(d["detected_rbox"][:2]) - true[:2])) < 5]
            assert len(near) == 1, (f["frame"], shape, f["detections"])
            ids[shape].add(near[0]["id"])
            lag = np.hypot(*(np.array(near[0]["rbox"][:2]) - true[:2]))
            assert lag < (1.5 if shape == "rectangle" else 0.25 * true[3] + 3)  # follows the slide
    assert len(ids["ellipse"]) == len(ids["rectangle"]) == 1 and ids["ellipse"] != ids["rectangle"]
    drawn = cv2.VideoCapture(str(tmp_path / "out" / "clip.mp4"))
    assert drawn.get(cv2.CAP_PROP_FRAME_COUNT) == 20
    ok, first = drawn.read()
    assert ok and first.shape == (240, 320, 3)
    for shape, rbox in (("ellipse", cans[0]), ("rectangle", box)):  # outlines in the paper's colours, via mp4v
        near = np.abs(first.astype(int) - SHAPE_COLOURS_BGR[shape]).max(axis=2) < 50
        near_input = np.abs(frames[0].astype(int) - SHAPE_COLOURS_BGR[shape]).max(axis=2) < 50
        v, u = np.nonzero(near)
        assert len(u) > 50 and near_input.sum() < 5
        assert np.hypot(u.mean() - rbox[0], v.mean() - rbox[1]) < 6
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["clip.json", "clip.mp4"]


def test_live_reader_keeps_only_the_newest_frame(tmp_path):
    frames, _, _ = _moving_shapes(30)
    _write_clip(tmp_path / "clip.mp4", frames)
    capture = cv2.VideoCapture(str(tmp_path / "clip.mp4"))
    ok, first = capture.read()
    reader = _Reader(capture, live=True, first=first, max_frames=None)
    got = [reader.frames.get()[0]]  # the first frame, taken before the decoder can make it stale
    reader.start()
    while (item := reader.frames.get()) is not _END:  # a consumer slower than the decoder
        got.append(item[0])
        time.sleep(0.05)
    assert got == sorted(set(got)) and got[0] == 0 and got[-1] == 29  # in order, ending on the newest
    assert reader.dropped == 30 - len(got) and reader.dropped > 0


@pytest.mark.parametrize("make,needle", [
    (lambda p: p.write_bytes(b"not a video at all" * 100), "clip.mp4"),
    (lambda p: None, "no such video"),
])
def test_unreadable_video_is_one_line_error_and_writes_nothing(tmp_path, make, needle):
    make(tmp_path / "clip.mp4")
    result = _cli("detect", tmp_path / "clip.mp4", "--weights", "classical", "--out", tmp_path / "out")
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0]
    assert not (tmp_path / "out").exists()


def test_missing_camera_is_one_line_error():
    result = _cli("detect", "97", "--weights", "classical", "--out", "/nonexistent/out")
    assert result.exit_code == 2 and result.output.startswith("error: camera 97 cannot be opened")
    assert result.output.count("\n") == 1
