"""``--weights ultralytics:PATH`` (the peer benchmark's detector): an Ultralytics YOLO-OBB ONNX export run by
onnxruntime in the project's environment gives back the boxes in the original image's pixels, the boxes
``YOLO(pt).predict`` gives in the peer's own environment, and Ultralytics' Fast NMS on the probabilistic IoU."""

from __future__ import annotations

import json
import math
import os
import subprocess
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from cli_checks import error_line, invoke
from synthgen.geometry import angle_diff_deg, rbox_iou, rbox_to_polygon

ROOT = Path(__file__).resolve().parents[1]
# The peer's environment and trained weights (make bench-peer); elsewhere name them with these variables.
PEER_PYTHON = Path(os.environ.get("SYNTHGEN_PEER_PYTHON", ROOT / ".peer-venv" / "bin" / "python"))
PEER_WEIGHTS = Path(os.environ.get("SYNTHGEN_PEER_WEIGHTS", ROOT / "runs" / "bench" / "peer" / "weights" / "best.pt"))


class MomentsOBB(torch.nn.Module):
    """A stand-in YOLOv8-OBB network with the export's output layout ``(1, 4 + 2 + 1, anchors)``: every
    anchor of the strides 8, 16 and 32 holds the rotated box of the red pixels' moments (centre, and sides
    ``sqrt(12 var)`` along the principal axes, in canvas px with pixel k spanning [k, k + 1]), class
    scores 0.3 (ellipse) and 0.9 (rectangle) times the reddest pixel's redness, and its angle in radians."""

    def forward(self, images):
        red = torch.relu(images[:, 0] - images[:, 1])[0]  # R - G: 1 on pure red (RGB input), 0 on grey
        rows, cols = red.shape
        y = (torch.arange(rows, dtype=torch.float32) + 0.5)[:, None]
        x = (torch.arange(cols, dtype=torch.float32) + 0.5)[None, :]
        mass = red.sum()
        cx, cy = (red * x).sum() / mass, (red * y).sum() / mass
        vxx, vyy = (red * (x - cx) ** 2).sum() / mass, (red * (y - cy) ** 2).sum() / mass
        vxy = (red * (x - cx) * (y - cy)).sum() / mass
        spread = torch.sqrt(((vxx - vyy) / 2) ** 2 + vxy**2)
        w, h = torch.sqrt(12 * ((vxx + vyy) / 2 + spread)), torch.sqrt(12 * ((vxx + vyy) / 2 - spread))
        angle = 0.5 * torch.atan2(2 * vxy, vxx - vyy)
        ones = torch.cat([torch.nn.functional.avg_pool2d(images[:, :1], s).flatten(2) for s in (8, 16, 32)], 2) * 0 + 1
        peak = red.max()
        rows_out = [cx, cy, w, h, 0.3 * peak, 0.9 * peak, angle]
        return torch.cat([v * ones for v in rows_out], dim=1)


def _export(module: torch.nn.Module, path: Path, dynamic: bool, metadata: dict) -> Path:
    """``module`` as ONNX with ``metadata``, of any rows and columns or of 416 x 416 alone, by the
    TorchScript exporter that Ultralytics' own ``export(format="onnx")`` uses."""
    import onnx

    axes = {"images": {2: "rows", 3: "cols"}, "output0": {2: "anchors"}} if dynamic else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's deprecation notes
        torch.onnx.export(module.eval(), (torch.zeros(1, 3, 416, 416),), str(path), input_names=["images"],
                          output_names=["output0"], dynamo=False, dynamic_axes=axes)
    proto = onnx.load(str(path))
    onnx.helper.set_model_props(proto, metadata)
    onnx.save(proto, str(path))
    return path


ULTRALYTICS_META = {"task": "obb", "end2end": "False", "stride": "32", "imgsz": "[416, 416]",
                    "names": "{0: 'ellipse', 1: 'rectangle'}", "description": "Ultralytics YOLOv8n-obb model (test)"}


@pytest.fixture(scope="module")
def onnx_extra():
    for name in ("onnx", "onnxruntime"):
        pytest.importorskip(name, reason="the onnx extra is not installed (pip install -e '.[onnx]')")


@pytest.fixture(scope="module")
def moments_onnx(onnx_extra, tmp_path_factory):
    folder = tmp_path_factory.mktemp("peer-onnx")
    return {name: _export(MomentsOBB(), folder / f"{name}.onnx", name == "dynamic", ULTRALYTICS_META)
            for name in ("dynamic", "static")}


def _red_box_image(rbox, size=(480, 640), supersample=8) -> np.ndarray:
    """A grey BGR image with the rotated box ``rbox`` (pixel centres) in pure red, its edges anti-aliased."""
    big = np.full((size[0] * supersample, size[1] * supersample, 3), 90, np.uint8)
    corners = (rbox_to_polygon(rbox) + 0.5) * supersample  # pixel edges, scaled
    cv2.fillPoly(big, [np.round(corners * 16).astype(np.int32)], (0, 0, 255), cv2.LINE_8, shift=4)
    return cv2.resize(big, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def test_letterbox_is_ultralytics_minimal_rectangle_or_the_export_square():
    from detector.ultralytics_peer import letterbox

    image = np.zeros((480, 640, 3), np.uint8)
    canvas, gains, pad = letterbox(image, (416, 416), auto=True, stride=32)
    assert canvas.shape == (320, 416, 3) and gains == (0.65, 0.65) and pad == (0, 4)  # 312 rows, 8 padded
    assert (canvas[:4] == 114).all() and (canvas[-4:] == 114).all() and (canvas[4:-4] == 0).all()
    canvas, gains, pad = letterbox(image, (416, 416), auto=False, stride=32)
    assert canvas.shape == (416, 416, 3) and pad == (0, 52) and (canvas[:52] == 114).all()


@pytest.mark.parametrize("export", ["dynamic", "static"])
def test_onnx_peer_gives_the_box_back_in_image_pixels(moments_onnx, export):
    from detector.detect import load

    detector = load(f"ultralytics:{moments_onnx[export]}", conf=0.25)
    assert detector.auto == (export == "dynamic") and detector.name == "yolov8n-obb"
    for rbox in ([300.0, 200.0, 160.0, 70.0, 25.0], [420.5, 310.25, 90.0, 60.0, -60.0]):
        rbox = np.array(rbox)
        # thousands of anchors hold the same box: NMS leaves one, of the best class, its score the model's
        (det,) = detector.detect(_red_box_image(rbox))
        assert det.shape == "rectangle" and det.score == pytest.approx(0.9, abs=1e-4)
        np.testing.assert_allclose(det.rbox[:2], rbox[:2], atol=0.15)  # centre: padding, gain and the half pixel
        np.testing.assert_allclose(det.rbox[2:4], rbox[2:4], atol=0.5)
        assert abs(angle_diff_deg(det.rbox[4], rbox[4], 180.0)) < 0.5
    assert detector.detect(_red_box_image(np.array([300.0, 200.0, 160.0, 70.0, 25.0])), conf=0.95) == []


def test_fast_nms_drops_a_box_overlapped_by_a_dropped_one_and_probiou_is_one_for_equal_boxes():
    from synthgen.geometry import fast_nms, probiou_matrix, rotated_nms

    boxes = torch.tensor([[100.0, 100, 60, 30, 10], [114, 100, 60, 30, 10], [128, 100, 60, 30, 10],
                          [300, 100, 60, 30, 10]], dtype=torch.float64)
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6], dtype=torch.float64)
    iou = probiou_matrix(boxes, boxes)
    assert torch.allclose(iou.diagonal(), torch.ones(4, dtype=torch.float64), atol=1e-3)
    assert iou[0, 1] > 0.5 and iou[1, 2] > 0.5 and iou[0, 2] < 0.5 and iou[0, 3] < 1e-3
    assert fast_nms(boxes, scores, 0.5).tolist() == [0, 3]  # box 2 falls to box 1, which box 0 dropped
    assert rotated_nms(boxes, scores, 0.45).tolist() == [0, 2, 3]  # greedy keeps it


class ChainOBB(torch.nn.Module):
    """A 416 x 416 export whose first anchors hold a chain of rectangles 14 px apart (scores 0.9, 0.8, 0.7)
    and an ellipse on the first (0.6), in canvas px edges; every other anchor scores 0."""

    def __init__(self):
        super().__init__()
        out = torch.zeros(1, 7, 52 * 52 + 26 * 26 + 13 * 13)
        for k, (x, cls, score) in enumerate(((100.5, 1, 0.9), (114.5, 1, 0.8), (128.5, 1, 0.7), (100.5, 0, 0.6))):
            out[0, :4, k] = torch.tensor([x, 200.5, 60, 30])
            out[0, 4 + cls, k], out[0, 6, k] = score, math.radians(10)
        self.register_buffer("out", out)

    def forward(self, images):
        return self.out + 0 * images.mean()


def test_onnx_peer_keeps_boxes_as_ultralytics_nms_does(tmp_path, onnx_extra):
    """Per class, Fast NMS on the probabilistic IoU: the third box falls to the second, itself dropped."""
    from detector.detect import load

    path = _export(ChainOBB(), tmp_path / "chain.onnx", dynamic=False, metadata=ULTRALYTICS_META)
    kept = load(f"ultralytics:{path}", conf=0.25).detect(np.zeros((416, 416, 3), np.uint8))
    assert [(d.shape, round(d.score, 3)) for d in kept] == [("rectangle", 0.9), ("ellipse", 0.6)]
    np.testing.assert_allclose(kept[0].rbox, [100.0, 200.0, 60.0, 30.0, 10.0], atol=1e-4)


def test_a_pt_without_ultralytics_says_how_to_get_the_onnx(tmp_path):
    try:
        import ultralytics  # noqa: F401
    except Exception:
        pass
    else:
        pytest.skip("Ultralytics imports here, so ultralytics:PATH.pt runs")
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.full((60, 80, 3), 90, np.uint8))
    (tmp_path / "best.pt").write_bytes(b"not read")
    line = error_line(invoke("detect", image, "--weights", f"ultralytics:{tmp_path / 'best.pt'}", "--out",
                             tmp_path / "det"),
                      "needs Ultralytics", "bench/peer_export.py", str(tmp_path / "best.onnx"))
    assert ".peer-venv" in line and not (tmp_path / "det").exists()
    error_line(invoke("detect", image, "--weights", f"ultralytics:{tmp_path / 'none.onnx'}"), "no such file",
               "peer_export.py")


def test_an_onnx_that_is_no_ultralytics_obb_export_is_refused(tmp_path, moments_onnx):
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.full((60, 80, 3), 90, np.uint8))
    (tmp_path / "junk.onnx").write_bytes(b"no model")
    error_line(invoke("detect", image, "--weights", f"ultralytics:{tmp_path / 'junk.onnx'}"), "is not an ONNX model")
    bare = _export(MomentsOBB(), tmp_path / "bare.onnx", dynamic=False, metadata={})
    error_line(invoke("detect", image, "--weights", f"ultralytics:{bare}"), "not an Ultralytics OBB export")


PREDICT = """
import json, sys
import cv2
from detector.ultralytics_peer import UltralyticsDetector
det = UltralyticsDetector(sys.argv[1], conf=float(sys.argv[2]))
print(json.dumps([[(d.shape, d.rbox.tolist(), d.score) for d in det.detect(cv2.imread(p))] for p in sys.argv[3:]]))
"""


def test_onnx_export_gives_the_boxes_of_ultralytics_own_predict(tmp_path, onnx_extra):
    """The trained peer through ``YOLO(pt).predict`` in its environment and through its ONNX export here."""
    if not PEER_PYTHON.is_file():
        pytest.skip(f"no peer environment at {PEER_PYTHON} (make .peer-venv/.installed, or set SYNTHGEN_PEER_PYTHON)")
    if not PEER_WEIGHTS.is_file():
        pytest.skip(f"no trained peer at {PEER_WEIGHTS} (make bench-peer, or set SYNTHGEN_PEER_WEIGHTS)")
    check = subprocess.run([PEER_PYTHON, "-c", "import ultralytics, onnx"], capture_output=True, text=True)
    if check.returncode:
        pytest.skip(f"{PEER_PYTHON} cannot import ultralytics and onnx: {check.stderr.strip().splitlines()[-1]}")
    from detector.detect import load

    pt = tmp_path / "peer.pt"
    pt.write_bytes(PEER_WEIGHTS.read_bytes())
    env = {**os.environ, "PYTHONPATH": str(ROOT), "YOLO_OFFLINE": "1", "YOLO_CONFIG_DIR": str(tmp_path / "cfg")}
    subprocess.run([PEER_PYTHON, ROOT / "bench" / "peer_export.py", pt], check=True, env=env, capture_output=True)
    rng = np.random.default_rng(0)
    images = []
    for k, size in enumerate(((480, 640), (500, 300))):  # padded below and above; left and right
        images.append(tmp_path / f"{k}.png")
        cv2.imwrite(str(images[-1]), _shapes_image(rng, size))
    conf = 0.01  # what eval scores with: many boxes, overlapping ones for the NMS
    run = subprocess.run([PEER_PYTHON, "-c", PREDICT, pt, str(conf), *images], check=True, env=env,
                         capture_output=True, text=True)
    theirs = json.loads(run.stdout.strip().splitlines()[-1])
    ours = load(f"ultralytics:{pt.with_suffix('.onnx')}", conf=conf)
    assert sum(map(len, theirs)) > 0
    for path, boxes in zip(images, theirs):
        mine = ours.detect(cv2.imread(str(path)))
        assert len(mine) == len(boxes)
        for shape, rbox, score in boxes:  # each of theirs has its twin among ours
            twin = max((d for d in mine if d.shape == shape), key=lambda d: rbox_iou(np.array(rbox), d.rbox))
            assert rbox_iou(np.array(rbox), twin.rbox) > 0.99 and abs(twin.score - score) < 1e-3


def _shapes_image(rng, size) -> np.ndarray:
    """A noisy table with cans and boxes seen from above: filled ellipses and rotated rectangles, blurred."""
    image = rng.normal(120, 20, (*size, 3)).clip(0, 255).astype(np.uint8)
    for _ in range(6):
        centre, axes = rng.uniform(40, np.array(size[::-1]) - 40), rng.uniform(25, 70, 2)
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        if rng.random() < 0.5:
            cv2.ellipse(image, (tuple(centre), tuple(axes), rng.uniform(0, 180)), colour, -1, cv2.LINE_AA)
        else:
            corners = rbox_to_polygon(np.array([*centre, *axes, rng.uniform(-90, 90)]))
            cv2.fillPoly(image, [np.round(corners).astype(np.int32)], colour, cv2.LINE_AA)
    return cv2.GaussianBlur(image, (3, 3), 0)
