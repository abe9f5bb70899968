"""Detector unit tests: network shapes, anchors, loss, augmentation, metrics, NMS use, classical baseline.

``make_toy_dataset`` writes a real COCO-rotated dataset (INTERFACES §4) of filled ellipses and
rectangles drawn with OpenCV on noise: real images with exact labels, independent of the renderer.
"""

from __future__ import annotations

import dataclasses
import re
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from detector.anchors import fit_anchors, kmeans_sizes, wh_iou
from detector.data import Augmentation, RboxDataset, collate, load_split, mosaic, prepare
from detector.detect import Detection, torch_threads
from detector.ema import MAX_DECAY, WeightAverage
from detector.evaluate import average_precision, compute_metrics
from detector.loss import angle_term, build_targets, detection_loss, ignore_mask, predicted_iou
from detector.model import PRESETS, ModelConfig, RotatedDetector, decode, preset_config
from synthgen.errors import UserError
from synthgen.geometry import rbox_iou_matrix, rbox_to_polygon

torch.set_num_threads(1)


def draw_shape(image: np.ndarray, shape: str, rbox, colour) -> None:
    """Fill one labelled shape into ``image`` exactly as its rbox describes it."""
    cx, cy, w, h, a = (float(v) for v in rbox)
    if shape == "ellipse":
        cv2.ellipse(image, ((cx, cy), (w, h), a), colour, -1, cv2.LINE_AA)
    else:
        cv2.fillPoly(image, [np.round(rbox_to_polygon(np.array(rbox)) * 16).astype(np.int32)], colour,
                     cv2.LINE_AA, shift=4)


def toy_image(rng: np.random.Generator, width: int, height: int, n_max: int = 3, size=(18, 44)):
    """A noise background with 1..n_max non-overlapping filled shapes; returns (image, labels)."""
    base = rng.integers(40, 200, 3)
    noise = cv2.GaussianBlur(rng.normal(0, 40, (height, width, 3)), (0, 0), 2)
    image = np.clip(base + noise, 0, 255).astype(np.uint8)
    labels, masks = [], np.zeros((height, width), np.uint8)
    for _ in range(50):
        if len(labels) >= rng.integers(1, n_max + 1):
            break
        shape = ["ellipse", "rectangle"][int(rng.integers(2))]
        w = rng.uniform(*size)
        h = w * rng.uniform(0.45, 0.85)
        a = rng.uniform(-90, 90)
        cx, cy = rng.uniform(w / 2 + 2, width - w / 2 - 2), rng.uniform(w / 2 + 2, height - w / 2 - 2)
        m = np.zeros_like(masks)
        draw_shape(m, shape, [cx, cy, w, h, a], 1)
        if (m & masks).any():
            continue
        masks |= m
        colour = tuple(int(c) for c in (base + rng.choice([-1, 1], 3) * rng.integers(60, 90, 3)) % 256)
        draw_shape(image, shape, [cx, cy, w, h, a], colour)
        labels.append((shape, [cx, cy, w, h, a]))
    return image, labels


def make_toy_dataset(root: Path, counts: dict[str, int], seed: int = 0, width: int = 128, height: int = 96,
                     **shape_kw) -> Path:
    """A COCO-rotated dataset of toy images under ``root``: ``counts`` maps split -> number of images."""
    from synthgen.geometry import normalize_rbox

    cats = [{"id": 1, "name": "ellipse"}, {"id": 2, "name": "rectangle"}]
    ann_id = 0
    for s, (split, n) in enumerate(counts.items()):
        (root / "images" / split).mkdir(parents=True, exist_ok=True)
        images, anns = [], []
        for i in range(n):
            image, labels = toy_image(np.random.default_rng([seed, s, i]), width, height, **shape_kw)
            name = f"{i:06d}.png"
            cv2.imwrite(str(root / "images" / split / name), image)
            images.append({"id": i, "file_name": name, "width": width, "height": height,
                           "camera": {"fx": 100.0, "fy": 100.0, "cx": width / 2, "cy": height / 2}})
            for shape, rbox in labels:
                rbox = normalize_rbox(np.array(rbox)).tolist()
                poly = rbox_to_polygon(np.array(rbox))
                x0, y0 = poly.min(axis=0)
                x1, y1 = poly.max(axis=0)
                ann_id += 1
                anns.append({"id": ann_id, "image_id": i, "category_id": 1 if shape == "ellipse" else 2,
                             "bbox": [x0, y0, x1 - x0, y1 - y0], "area": rbox[2] * rbox[3], "iscrowd": 0,
                             "segmentation": [poly.ravel().tolist()], "rbox": rbox, "shape": shape,
                             "object": "toy", "visibility": 1.0})
        (root / "annotations").mkdir(parents=True, exist_ok=True)
        (root / "annotations" / f"instances_{split}.json").write_text(
            json.dumps({"images": images, "annotations": anns, "categories": cats}))
    return root


# --- network -------------------------------------------------------------------------------------

@pytest.mark.parametrize("preset,size", [("cpu", 128), ("paper", 64)])
def test_module_output_shapes(preset, size):
    config = preset_config(preset, size)
    model = RotatedDetector(config, torch.ones(config.num_anchors, 3)).eval()
    x = torch.rand(2, 3, size, size)
    with torch.no_grad():
        ys = model.backbone(x)
        assert [y.shape[-1] for y in ys] == [size // 8, size // 16, size // 32]
        assert [y.shape[1] for y in ys] == list(model.backbone.out_channels)
        fms = model.ifpf(ys)
        assert [tuple(f.shape[1:]) for f in fms] == [(config.neck, size // s, size // s) for s in (8, 16, 32)]
        assert model.inception(fms[1]).shape == fms[1].shape
        raw = model(x)
    assert raw.shape == (2, size // 16, size // 16, config.num_anchors, 6 + config.num_classes)


def test_the_head_residual_at_the_neck_width_is_lighter_and_old_configs_keep_the_fused_one():
    config = preset_config("cpu", 128)
    fused = RotatedDetector(dataclasses.replace(config, fused_residual=True), torch.ones(config.num_anchors, 3))
    narrow = RotatedDetector(dataclasses.replace(config, fused_residual=False), torch.ones(config.num_anchors, 3))
    width = lambda m: m.head.residual.body[1][0].out_channels  # noqa: E731 - the residual's output conv
    assert (width(fused), width(narrow)) == (6 * config.neck, config.neck)
    assert sum(p.numel() for p in narrow.parameters()) < 0.6 * sum(p.numel() for p in fused.parameters())
    x = torch.rand(1, 3, 128, 96)
    with torch.no_grad():
        assert narrow.eval()(x).shape == fused.eval()(x).shape == (1, 8, 6, config.num_anchors, 8)
    stored = {k: v for k, v in config.to_json().items() if k not in ("fused_residual", "cell_margin")}
    old = ModelConfig.from_json(stored)  # a checkpoint written before these fields existed
    assert old.fused_residual and old.cell_margin == 0.0


def test_torch_threads_holds_the_count_in_the_block_and_restores_it_after_an_error():
    before = torch.get_num_threads()
    target = 1 if before != 1 else 2
    with pytest.raises(ValueError):
        with torch_threads(target):
            assert torch.get_num_threads() == target
            raise ValueError("the block fails")
    assert torch.get_num_threads() == before


def test_paper_preset_is_full_darknet53():
    config = PRESETS["paper"]
    assert (config.width, config.depth, config.img) == (1.0, (1, 2, 8, 8, 4), 416)
    model = RotatedDetector(config, torch.ones(config.num_anchors, 3))
    assert model.backbone.out_channels == (256, 512, 1024)
    backbone_params = sum(p.numel() for p in model.backbone.parameters())
    assert 40e6 < backbone_params < 41e6  # Darknet-53 without its classifier: 40.6 M


def test_decode_of_zero_outputs_is_the_anchor_at_the_cell_centre():
    anchors = torch.tensor([[40.0, 20.0, 30.0], [10.0, 10.0, -60.0]])
    raw = torch.zeros(1, 2, 3, 2, 8)
    rboxes, obj, cls = decode(raw, anchors, cell_margin=0.0)
    assert torch.allclose(rboxes[0, 1, 2, 0], torch.tensor([2.5 * 16, 1.5 * 16, 40.0, 20.0, 30.0]))
    assert torch.allclose(rboxes[0, 0, 0, 1], torch.tensor([8.0, 8.0, 10.0, 10.0, -60.0]))
    assert torch.allclose(obj, torch.full_like(obj, 0.5)) and cls.shape == (1, 2, 3, 2, 2)


def test_bad_preset_and_size_are_user_errors():
    with pytest.raises(UserError, match="preset"):
        preset_config("huge")
    with pytest.raises(UserError, match="multiple of 32"):
        preset_config("cpu", 100)


# --- anchors -------------------------------------------------------------------------------------

def test_kmeans_recovers_planted_clusters():
    rng = np.random.default_rng(3)
    planted = np.array([[12.0, 6.0], [40.0, 30.0], [110.0, 45.0]])
    wh = np.concatenate([c * rng.normal(1.0, 0.03, (200, 2)) for c in planted])
    sizes = kmeans_sizes(wh, 3, np.random.default_rng(0))
    assert np.allclose(sizes, planted, rtol=0.05)
    assert wh_iou(wh, sizes).max(axis=1).mean() > 0.9


def test_fit_anchors_crosses_sizes_with_orientations():
    rng = np.random.default_rng(0)
    wh = np.concatenate([[20, 40] * rng.normal(1, 0.02, (50, 2)), [60, 30] * rng.normal(1, 0.02, (50, 2))])
    table = fit_anchors(wh, 2, (-90, -45, 0, 45), np.random.default_rng(1))
    assert table.shape == (8, 3)
    assert np.all(table[:, 0] >= table[:, 1])  # normalised: w >= h
    assert np.allclose(table[:4, 2], [-90, -45, 0, 45]) and np.allclose(table[4:, 2], [-90, -45, 0, 45])
    assert np.allclose(table[0, :2], [40, 20], rtol=0.05) and np.allclose(table[4, :2], [60, 30], rtol=0.05)


# --- loss ----------------------------------------------------------------------------------------

ANCHORS = torch.tensor([[32.0, 30.0, a] for a in (-90.0, -45.0, 0.0, 45.0)] + [[60.0, 20.0, a] for a in
                                                                                  (-90.0, -45.0, 0.0, 45.0)])


def _label(cls, w, h, angle, cx=40.0, cy=40.0):
    return torch.tensor([[0.0, cls, cx, cy, w, h, angle]])


def test_periodic_angle_term_is_smooth_across_the_90_degree_boundary():
    # Offsets of +89 and -89 deg from the anchor describe boxes 2 deg apart.
    tg = build_targets(_label(1, 60.0, 20.0, 0.0), ANCHORS, (5, 5), "periodic")
    tg = dataclasses.replace(tg, dangle_deg=torch.tensor([-89.0]))
    pred = torch.deg2rad(torch.tensor([89.0]))
    two_degrees = float(np.radians(2.0)) ** 2
    assert float(angle_term(pred, tg, "periodic")) == pytest.approx(two_degrees, rel=1e-3)
    assert float(angle_term(pred, tg, "paper")) > 1.0  # the paper's BCE sees a 178 deg error


def test_periodic_targets_follow_the_box_not_its_label():
    # Two near-identical near-squares whose normalised labels differ by 90 deg (h overtakes w).
    a, b = _label(1, 30.0, 29.9, 44.0), _label(1, 30.0, 29.9, -46.0)
    for x in (a, b):
        tg = build_targets(x, ANCHORS, (5, 5), "periodic")
        assert abs(float(tg.dangle_deg)) <= 45 and int(tg.angle_k) == 4
        # a quarter turn of a square is the same square: no periodic loss, a large paper loss
        quarter = torch.deg2rad(tg.dangle_deg + 90.0)
        assert float(angle_term(quarter, tg, "periodic")) < 1e-10
        assert float(angle_term(quarter, tg, "paper")) > 0.5
    # an elongated rectangle whose anchor lies a quarter turn from its label: w and h swap
    anchor = torch.tensor([[32.0, 30.0, 89.0]])
    tg = build_targets(_label(1, 40.0, 30.0, 0.0), anchor, (5, 5), "periodic")
    assert float(tg.dangle_deg) == pytest.approx(1.0) and torch.allclose(tg.wh_cells, torch.tensor([[30, 40]]) / 16)
    tg = build_targets(_label(1, 40.0, 30.0, 0.0), anchor, (5, 5), "paper")
    assert float(tg.dangle_deg) == pytest.approx(-89.0) and torch.allclose(tg.wh_cells, torch.tensor([[40, 30]]) / 16)


def test_periodic_angle_term_ignores_circle_angles_and_square_quarter_turns():
    circle = build_targets(_label(0, 30.0, 29.9, 10.0), ANCHORS, (5, 5), "periodic")
    square = build_targets(_label(1, 30.0, 29.9, 10.0), ANCHORS, (5, 5), "periodic")
    rect = build_targets(_label(1, 60.0, 20.0, 10.0), ANCHORS, (5, 5), "periodic")
    off = torch.deg2rad(circle.dangle_deg) + torch.deg2rad(torch.tensor([37.0]))
    assert float(angle_term(off, circle, "periodic")) == 0.0
    assert float(angle_term(off, circle, "paper")) > float(angle_term(torch.deg2rad(circle.dangle_deg), circle, "paper"))
    quarter = torch.deg2rad(square.dangle_deg + 90.0)
    assert float(angle_term(quarter, square, "periodic")) < 1e-10
    half = torch.deg2rad(rect.dangle_deg + 180.0)
    assert float(angle_term(half, rect, "periodic")) < 1e-10
    assert float(angle_term(torch.deg2rad(rect.dangle_deg + 90.0), rect, "periodic")) > 0.2


def test_positive_iou_adds_responsible_anchors_and_keeps_the_best():
    label = _label(1, 60.0, 20.0, -45.0)  # exactly anchor 5
    single = build_targets(label, ANCHORS, (5, 5), "periodic")
    assert single.a.tolist() == [5]
    assert build_targets(label, ANCHORS, (5, 5), "periodic", positive_iou=1.5).a.tolist() == [5]
    several = build_targets(label, ANCHORS, (5, 5), "periodic", positive_iou=0.3)
    assert 5 in several.a.tolist() and len(several.a) > 1
    assert len(set(several.gx.tolist())) == 1 and torch.all(several.offset_xy == several.offset_xy[0])


def _encode(tg, k, margin):
    """Raw outputs (8,) of responsible predictor ``k`` of targets ``tg`` that decode exactly to its label."""
    raw = torch.zeros(8)
    raw[0:2] = torch.logit((tg.offset_xy[k] + margin) / (1 + 2 * margin))
    raw[2:4] = torch.log(tg.wh_cells[k] * 16 / ANCHORS[tg.a[k]][:2])
    raw[4] = torch.tan(torch.deg2rad(tg.dangle_deg[k]))
    return raw


@pytest.mark.parametrize("mode,margin", [("paper", 0.0), ("periodic", 0.0), ("periodic", 0.5)])
def test_loss_gradient_vanishes_on_the_encoded_target(mode, margin):
    """Raw outputs that encode a label exactly are a stationary point of the box terms, and decode to it."""
    from synthgen.geometry import normalize_rbox

    label = _label(1, 50.0, 22.0, 33.0, cx=41.0, cy=27.0)
    tg = build_targets(label, ANCHORS, (5, 5), mode, cell_margin=margin)
    raw = torch.zeros(1, 5, 5, len(ANCHORS), 8)
    for k in range(len(tg.a)):
        raw[tg.b[k], tg.gy[k], tg.gx[k], tg.a[k]] = _encode(tg, k, margin)
    raw.requires_grad_(True)
    loss, terms = detection_loss(raw, label, ANCHORS, mode, cell_margin=margin, box_loss="terms")
    loss.backward()
    rboxes, _, _ = decode(raw.detach(), ANCHORS, cell_margin=margin)
    for k in range(len(tg.a)):
        at = (tg.b[k], tg.gy[k], tg.gx[k], tg.a[k])
        assert torch.allclose(raw.grad[at][0:5], torch.zeros(5), atol=1e-5)
        assert np.allclose(normalize_rbox(rboxes[at].double().numpy()), label[0, 2:].numpy(), atol=1e-3)
    assert terms["size"] < 1e-10 and terms["angle"] < 2e-5 + (1.0 if mode == "paper" else 0.0)


def test_the_probiou_box_loss_pulls_predicted_boxes_onto_their_label_and_replaces_the_three_terms():
    from synthgen.geometry import rbox_iou_pairwise

    label = _label(1, 50.0, 22.0, 33.0, cx=41.0, cy=27.0)
    tg = build_targets(label, ANCHORS, (5, 5), "periodic", positive_iou=0.3)
    at = (tg.b, tg.gy, tg.gx, tg.a)
    raw = torch.zeros(1, 5, 5, len(ANCHORS), 8, requires_grad=True)  # each anchor at its cell's centre
    step = torch.optim.Adam([raw], lr=0.05)

    def fit_iou():
        rboxes, _, _ = decode(raw.detach(), ANCHORS, cell_margin=0.0)
        return rbox_iou_pairwise(rboxes[at].double(), label[:, 2:].double().expand(len(tg.a), 5))

    before = fit_iou()
    for _ in range(300):
        loss, terms = detection_loss(raw, label, ANCHORS, positive_iou=0.3, box_loss="probiou")
        step.zero_grad()
        loss.backward()
        step.step()
    assert set(terms) == {"box", "obj", "noobj", "cls"}
    after = fit_iou()
    assert len(tg.a) > 1 and float(before.max()) < 0.7 and float(after.min()) > 0.95, (before, after)


def test_a_cell_margin_makes_the_two_nearest_neighbour_cells_responsible_too():
    # centre (41, 27): cell (2, 1) at stride 16, offset (0.5625, 0.6875): right and lower neighbours
    label = _label(1, 60.0, 20.0, -45.0, cx=41.0, cy=27.0)  # exactly anchor 5: one anchor per cell
    one = build_targets(label, ANCHORS, (5, 5), "periodic")
    three = build_targets(label, ANCHORS, (5, 5), "periodic", cell_margin=0.5)
    assert list(zip(one.gx.tolist(), one.gy.tolist())) == [(2, 1)]
    assert sorted(zip(three.gx.tolist(), three.gy.tolist())) == [(2, 1), (2, 2), (3, 1)]
    centres = (three.offset_xy + torch.stack([three.gx, three.gy], dim=1)) * 16
    assert torch.allclose(centres, torch.tensor([[41.0, 27.0]]).expand(3, 2))
    assert three.offset_xy.min() > -0.5 and three.offset_xy.max() < 1.5
    # a centre in the grid's corner cell, near its outer borders: no neighbour outside the grid
    corner = build_targets(_label(1, 60.0, 20.0, -45.0, cx=3.0, cy=3.0), ANCHORS, (5, 5), "periodic",
                           cell_margin=0.5)
    assert list(zip(corner.gx.tolist(), corner.gy.tolist())) == [(0, 0)]


def test_iou_objectness_targets_the_iou_of_the_predicted_box():
    for cls, shape_iou in ((1, 0.25), (0, 0.25)):  # half the width and height, same centre: IoU 1/4
        label = _label(cls, 50.0, 22.0, 33.0, cx=41.0, cy=27.0)
        tg = build_targets(label, ANCHORS, (5, 5), "periodic", cell_margin=0.5)
        p = torch.stack([_encode(tg, k, 0.5) for k in range(len(tg.a))])
        anc = ANCHORS[tg.a]
        assert torch.allclose(predicted_iou(p, anc, tg, 0.5), torch.ones(len(p)), atol=1e-4)
        p[:, 2:4] -= float(np.log(2.0))
        assert torch.allclose(predicted_iou(p, anc, tg, 0.5), torch.full((len(p),), shape_iou), atol=2e-3)
    raw = torch.zeros(1, 5, 5, len(ANCHORS), 8)
    tg = build_targets(label, ANCHORS, (5, 5), "periodic")
    raw[tg.b[0], tg.gy[0], tg.gx[0], tg.a[0], 5] = 10.0  # confident, but its box is the bare anchor
    binary = detection_loss(raw, label, ANCHORS, iou_objectness=False)[1]["obj"]
    aware = detection_loss(raw, label, ANCHORS, iou_objectness=True)[1]["obj"]
    assert binary < 1e-3 < aware  # the IoU target punishes confidence in a poor box


def test_anchor_fit_targets_each_anchors_fit_relative_to_the_labels_best_anchor():
    label = _label(1, 50.0, 24.0, 20.0, cx=41.0, cy=27.0)
    tg = build_targets(label, ANCHORS, (5, 5), "periodic", positive_iou=0.2)
    centred = torch.tensor([[0.0, 0.0, 50.0, 24.0, 20.0]], dtype=torch.float64)
    fit = rbox_iou_matrix(centred, torch.cat([torch.zeros(len(ANCHORS), 2), ANCHORS], 1).double())[0]
    assert len(tg.a) > 2  # the best anchor and others the lower --positive-iou adds
    assert torch.allclose(tg.anchor_fit.double(), fit[tg.a] / fit.max(), atol=1e-6)
    assert float(tg.anchor_fit.max()) == pytest.approx(1.0) and float(tg.anchor_fit.min()) < 0.9
    raw = torch.zeros(1, 5, 5, len(ANCHORS), 8, requires_grad=True)
    with torch.no_grad():  # every responsible confidence at its anchor's fit
        raw[tg.b, tg.gy, tg.gx, tg.a, 5] = torch.logit(tg.anchor_fit)
    for anchor_fit in (True, False):  # the confidence terms pull those predictors only under binary targets
        raw.grad = None
        detection_loss(raw, label, ANCHORS, positive_iou=0.2, anchor_fit=anchor_fit)[0].backward()
        pull = float(raw.grad[tg.b, tg.gy, tg.gx, tg.a, 5].abs().max())
        assert (pull < 1e-6) == anchor_fit, (anchor_fit, pull)


def test_predictors_whose_box_overlaps_a_label_are_kept_out_of_the_background():
    torch.manual_seed(3)
    raw = torch.randn(2, 6, 8, len(ANCHORS), 8) * 0.5
    boxes = decode(raw, ANCHORS, cell_margin=0.0)[0]
    labels = []
    for b in range(2):  # labels near some predicted boxes: some predictors overlap one above 0.5, most do not
        picked = boxes[b].reshape(-1, 5)[torch.randperm(6 * 8 * len(ANCHORS))[:3]]
        picked[:, :2] += torch.randn(3, 2) * 4
        labels.append(torch.cat([torch.full((3, 1), float(b)), torch.zeros(3, 1), picked], dim=1))
    labels = torch.cat(labels)
    mask = ignore_mask(raw, ANCHORS, labels, 0.5, 0.0)
    for b in range(2):
        iou = rbox_iou_matrix(boxes[b].reshape(-1, 5).double(), labels[labels[:, 0] == b, 2:7].double())
        assert torch.equal(mask[b].reshape(-1), iou.max(dim=1).values > 0.5)  # the matrix, thresholded
    assert 3 <= int(mask.sum()) < mask.numel() // 4


def test_an_ignored_label_is_neither_positive_nor_negative():
    label = _label(1, 50.0, 22.0, 33.0, cx=41.0, cy=27.0)
    tg = build_targets(label, ANCHORS, (5, 5), "periodic")
    at = (int(tg.b), int(tg.gy), int(tg.gx), int(tg.a), 5)  # its responsible predictor's objectness

    def objectness_grad(labels):
        raw = torch.zeros(1, 5, 5, len(ANCHORS), 8, requires_grad=True)
        loss, terms = detection_loss(raw, labels, ANCHORS, positive_iou=0.3)
        loss.backward()
        return float(raw.grad[at]), terms, raw.grad

    pulled, _, _ = objectness_grad(label)
    pushed, _, background = objectness_grad(torch.zeros((0, 7)))
    left, terms, grad = objectness_grad(torch.cat([label, torch.ones(1, 1)], dim=1))
    assert pulled < 0 < pushed  # a label pulls its predictor up; an empty image pushes it down
    assert left == 0.0  # flagged ignore: neither
    assert terms["box"] == terms["obj"] == terms["cls"] == 0.0  # the default box loss: ProbIoU's one term
    assert terms["noobj"] > 0 and torch.equal(grad[..., :5], torch.zeros_like(grad[..., :5]))
    assert (grad[..., 5] == background[..., 5]).float().mean() > 0.9  # elsewhere the background as usual
    unflagged = torch.cat([label, torch.zeros(1, 1)], dim=1)  # an explicit 0 flag is an ordinary label
    assert objectness_grad(unflagged)[0] == pytest.approx(pulled)


# --- evaluation ----------------------------------------------------------------------------------

def _gt(*rows):
    return np.array(rows, dtype=np.float64).reshape(-1, 6)


def test_average_precision_all_point_by_hand():
    # TP, FP, TP over 4 ground truths: precision envelope 1 on [0, .25], 2/3 on (.25, .5]
    ap, precision, recall = average_precision(np.array([1, 0, 1]), 4)
    assert ap == pytest.approx(0.25 + 0.25 * 2 / 3)
    assert np.allclose(recall, [0.25, 0.25, 0.5]) and np.allclose(precision, [1, 0.5, 2 / 3])


def test_map_of_perfect_predictions_is_one():
    gts = [_gt([0, 30, 40, 30, 20, 10], [1, 80, 50, 40, 15, -30]), _gt([1, 60, 60, 25, 25, 5])]
    preds = [[Detection("ellipse" if g[0] == 0 else "rectangle", g[1:].copy(), 0.9) for g in image] for image in gts]
    metrics, curves = compute_metrics(preds, gts)
    assert metrics["mAP@0.5"] == 1.0 and metrics["mAP@0.5:0.95"] == pytest.approx(1.0)
    assert metrics["centre_error_px"] == 0.0 and metrics["angle_error_deg"] == pytest.approx(0.0, abs=1e-9)
    assert metrics["per_class"]["rectangle"]["n_gt"] == 2 and np.allclose(curves["ellipse"][0], [1.0])


def test_map_with_known_misses_and_localisation_errors():
    # Ellipses: 4 ground truths; detections TP (0.9), FP far away (0.8), TP (0.7); two missed.
    e = [[0, 20, 20, 20, 10, 0], [0, 60, 20, 20, 10, 30], [0, 20, 60, 20, 10, 60], [0, 60, 60, 20, 10, -60]]
    gts = [_gt(*e[:2]), _gt(*e[2:])]
    preds = [[Detection("ellipse", np.array(e[0][1:], float), 0.9), Detection("ellipse", np.array([200, 200, 20, 10, 0.0]), 0.8)],
             [Detection("ellipse", np.array(e[2][1:], float), 0.7)]]
    # Rectangle: one ground truth, one detection shifted along its long side so that IoU = 0.72
    # (a true positive at thresholds 0.50..0.70, 5 of 10) and turned by 0: angle error 0.
    w = 40.0
    dx = w * (1 - 0.72) / (1 + 0.72)
    gts[0] = np.vstack([gts[0], _gt([1, 100, 100, w, 20, 0])])
    preds[0].append(Detection("rectangle", np.array([100 + dx, 100, w, 20, 0.0]), 0.6))
    metrics, _ = compute_metrics(preds, gts)
    ellipse, rect = metrics["per_class"]["ellipse"], metrics["per_class"]["rectangle"]
    assert ellipse["AP@0.5"] == pytest.approx(0.25 + 0.25 * 2 / 3)
    assert rect["AP@0.5"] == 1.0 and rect["AP@0.5:0.95"] == pytest.approx(0.5)
    assert rect["centre_error_px"] == pytest.approx(dx)
    assert metrics["mAP@0.5"] == pytest.approx((0.25 + 0.25 * 2 / 3 + 1.0) / 2)


def test_ignored_labels_are_neither_misses_nor_false_positives():
    # Ellipses: one ordinary label, two flagged ignore (last column); one of those is detected, with
    # the highest score, the other is not.
    rows = [[0, 30, 40, 30, 20, 10], [0, 90, 40, 30, 20, 0], [0, 150, 40, 30, 20, 0]]
    preds = [[Detection("ellipse", np.array(rows[1][1:], float), 0.95),
              Detection("ellipse", np.array(rows[0][1:], float), 0.9)]]
    flagged = [np.hstack([_gt(*rows), [[0], [1], [1]]])]
    metrics, _ = compute_metrics(preds, flagged)
    assert metrics["per_class"]["ellipse"]["AP@0.5"] == 1.0 and metrics["per_class"]["ellipse"]["n_gt"] == 1
    plain, _ = compute_metrics(preds, [_gt(*rows)])
    assert plain["per_class"]["ellipse"]["AP@0.5"] == pytest.approx(2 / 3)  # both found, one missed
    # Unflagged, the top detection's label is missing from the ground truth: then it is a false positive.
    missing, _ = compute_metrics(preds, [_gt(rows[0])])
    assert missing["per_class"]["ellipse"]["AP@0.5"] == pytest.approx(0.5)
    # A detection far from every label stays a false positive, ignored labels or not.
    preds[0].insert(0, Detection("ellipse", np.array([300, 300, 30, 20, 0.0]), 0.99))
    far, _ = compute_metrics(preds, flagged)
    assert far["per_class"]["ellipse"]["AP@0.5"] == pytest.approx(0.5)


def test_angle_error_respects_symmetry_and_skips_circles():
    gts = [_gt([0, 30, 30, 20, 20, 0], [1, 80, 80, 30, 30, 10], [1, 150, 150, 40, 20, 89])]
    preds = [[Detection("ellipse", np.array([30, 30, 20, 20, 45.0]), 0.9),      # circle: angle meaningless
              Detection("rectangle", np.array([80, 80, 30, 30, -78.0]), 0.9),   # square: 88 deg = -2 mod 90
              Detection("rectangle", np.array([150, 150, 40, 20, -87.0]), 0.9)]]  # 4 deg across the boundary
    metrics, _ = compute_metrics(preds, gts)
    assert metrics["per_class"]["ellipse"]["angle_error_deg"] is None
    assert metrics["angle_error_deg"] == pytest.approx((2 + 4) / 2)


# --- data ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("canvas", [(128, 128), (128, 96)])
def test_augmentation_moves_labels_with_the_image_and_keeps_its_up(canvas):
    rng = np.random.default_rng(7)
    _, labels = toy_image(rng, 160, 120, n_max=3)
    table = np.array([[0 if s == "ellipse" else 1, *r] for s, r in labels], float)
    mask = np.zeros((120, 160, 3), np.uint8)
    for s, r in labels:
        draw_shape(mask, s, r, (255, 255, 255))
    width, height = canvas
    maps = set()
    for seed in range(32):
        image, moved, A = prepare(mask, table, 128, np.random.default_rng(seed), Augmentation(), canvas)
        assert image.shape == (height, width, 3)
        maps.add(tuple(np.sign(np.round(A[:, :2].ravel(), 6))))
        drawn = np.zeros((height, width), np.uint8)
        for row in moved:
            draw_shape(drawn, "ellipse" if row[0] == 0 else "rectangle", row[1:], 1)
        seen = image[..., 0] > 150  # white shapes survive HSV gains; grey padding (114) does not
        iou = (seen & (drawn > 0)).sum() / (seen | (drawn > 0)).sum()
        assert iou > 0.9, (seed, iou)  # a wrong map gives far less: rasterising small shapes alone costs ~7 %
        corners = rbox_to_polygon(moved[:, 1:]).reshape(-1, 2)
        assert corners.min() >= -0.5 and (corners.max(axis=0) <= [width - 0.5, height - 0.5]).all()  # never cut
    # the signs of the linear map: scaled, mirrored left-right or not, never turned or upside down
    assert maps == {(1, 0, 0, 1), (-1, 0, 0, 1)}


def test_augmentation_keeps_a_top_the_image_border_cuts_cut_as_the_camera_frame_cuts_it():
    image = np.full((120, 160, 3), 200, np.uint8)
    # a top the image's left border cuts (it reaches x = -10) and a whole one
    labels = np.array([[1, 10.0, 60.0, 40.0, 30.0, 0.0], [0, 100.0, 50.0, 20.0, 16.0, 0.0]])
    aug = Augmentation(scale=(1.0, 1.25), flips=False)
    left_off = 0
    for seed in range(16):
        _, moved, A = prepare(image, labels, 160, np.random.default_rng(seed), aug, (160, 128))
        cut, whole = rbox_to_polygon(moved[:, 1:])
        assert whole.min() >= -0.5 and (whole.max(axis=0) <= [159.5, 127.5]).all(), "a whole top stays whole"
        seen = np.array([[0.0, 45.0], [30.0, 75.0]]) @ A[:, :2].T + A[:, 2]  # the cut top's part in the image
        assert seen.min() >= -0.5 and (seen.max(axis=0) <= [159.5, 127.5]).all(), "what the image shows stays"
        left_off += cut[:, 0].min() < -0.5
    # keeping the whole cut top on the canvas would shift the image right of the canvas's edge every time
    assert left_off >= 4, left_off


def test_augmentation_keeps_the_image_and_the_canvas_nested_as_a_camera_frame_and_the_detector_input_are():
    image = np.full((120, 160, 3), 255, np.uint8)
    labels = np.array([[0, 80.0, 60.0, 20.0, 16.0, 30.0], [1, 40.0, 90.0, 24.0, 14.0, -10.0]])
    filled = inside = 0
    for seed in range(32):
        _, _, A = prepare(image, labels, 160, np.random.default_rng(seed), Augmentation(), (160, 128))
        frame = np.array([[-0.5, -0.5], [159.5, -0.5], [-0.5, 119.5], [159.5, 119.5]]) @ A[:, :2].T + A[:, 2]
        lo, hi = frame.min(axis=0), frame.max(axis=0)
        # letterboxed, the image is 160 x 120 on a 160 x 128 canvas (4 px bands above and below at no zoom)
        covers = (lo <= -0.5 + 1e-6) & (hi >= [159.5 - 1e-6, 127.5 - 1e-6])
        within = (lo >= -0.5 - 1e-6) & (hi <= [159.5 + 1e-6, 127.5 + 1e-6])
        assert np.all(covers | within), (seed, lo, hi)  # on each axis: a crop of the frame, or all of it
        filled += covers[0]
        inside += within[0] and not covers[0]
    assert filled >= 8 and inside >= 8, (filled, inside)  # zooming in and out both happen


def test_a_mosaic_tiles_four_images_about_one_point_keeps_whole_labels_and_ignores_cut_ones():
    width, height = 96, 64
    ys, xs = np.mgrid[:height, :width]
    tiles = []
    for k in range(4):  # each pixel says which tile and which of its pixels it is
        rng = np.random.default_rng(k)
        boxes = [[0, *rng.uniform([0, 0], [width, height]), *rng.uniform(6, 20, 2), rng.uniform(-90, 90), 0.0]
                 for _ in range(12)]
        tiles.append((np.dstack([np.full_like(xs, 40 * (k + 1)), xs, ys]).astype(np.uint8), np.array(boxes)))
    for seed in range(8):
        image, labels = mosaic(tiles, np.random.default_rng(seed), Augmentation())
        owner = image[..., 0].astype(int) // 40 - 1
        assert set(np.unique(owner)) == {0, 1, 2, 3}
        xj, yj = int(np.argmax(owner[0] == 1)), int(np.argmax(owner[:, 0] == 2))  # the junction
        assert (owner[:yj, :xj] == 0).all() and (owner[yj:, xj:] == 3).all()
        found = 0
        for k, (_, boxes) in enumerate(tiles):
            x0, x1 = (xj, width) if k % 2 else (0, xj)
            y0, y1 = (yj, height) if k // 2 else (0, yj)
            offset = np.array([x0, y0]) - image[y0, x0, 1:]  # canvas px - tile px, read off the pixels
            assert (image[y0:y1, x0:x1, 1:].astype(int) + offset == np.dstack([xs, ys])[y0:y1, x0:x1]).all()
            shifted = boxes.copy()
            shifted[:, 1:3] += offset
            corners = rbox_to_polygon(shifted[:, 1:6])
            lo, hi = corners.min(axis=1), corners.max(axis=1)
            whole = ((lo >= (x0 - 0.5, y0 - 0.5)) & (hi <= (x1 - 0.5, y1 - 0.5))).all(axis=1)
            touching = ((hi >= (x0 - 0.5, y0 - 0.5)) & (lo <= (x1 - 0.5, y1 - 0.5))).all(axis=1)
            for box, is_whole, touches in zip(shifted, whole, touching):
                match = np.all(np.isclose(labels[:, 1:6], box[1:6]), axis=1)
                assert match.sum() == int(touches)
                if touches:
                    found += 1
                    assert labels[match][0, 6] == (0.0 if is_whole else 1.0)
        assert found == len(labels)
        assert (labels[:, 6] == 0).sum() > 0 and (labels[:, 6] == 1).sum() > 0


def test_the_training_canvas_fits_one_image_shape_and_falls_back_to_the_square():
    from detector.data import ImageRecord, training_canvas

    def records(*shapes):
        return [ImageRecord(Path("x.png"), w, h, np.zeros((0, 6)), 0) for w, h in shapes]

    assert training_canvas(records((640, 480), (640, 480)), 256) == (256, 192)
    assert training_canvas(records((480, 640)), 416) == (320, 416)  # 312 rounded up to a multiple of 32
    assert training_canvas(records((640, 480), (480, 640)), 256) == (256, 256)


def test_dataset_reads_coco_rotated_and_letterboxes(tmp_path):
    root = make_toy_dataset(tmp_path / "toy", {"train": 3}, width=160, height=120)
    path = root / "annotations" / "instances_train.json"
    doc = json.loads(path.read_text())
    doc["annotations"][0].update(iscrowd=1, ignore=1)  # the first label of image 0, flagged ignore
    path.write_text(json.dumps(doc))
    records = load_split(root, "train")
    assert len(records) == 3 and all(r.labels.shape[1] == 6 for r in records)
    assert records[0].ignore.tolist() == [True] + [False] * (len(records[0].labels) - 1)
    ds = RboxDataset(records, 128)
    images, labels = collate([ds[0], ds[1]])
    assert images.shape == (2, 3, 128, 128) and images.dtype == torch.uint8
    assert labels.shape == (len(records[0].labels) + len(records[1].labels), 8)
    assert labels[:, 7].tolist() == records[0].ignore.tolist() + [False] * len(records[1].labels)
    first = labels[labels[:, 0] == 0]
    # pixel centres: (79.5, 59.5), the image centre, lands on (63.5, 63.5), the canvas centre
    expected = records[0].labels[:, 1:5] * 0.8 + [63.5 - 0.8 * 79.5, 63.5 - 0.8 * 59.5, 0, 0]
    assert np.allclose(first[:, 2:6].numpy(), expected, atol=1e-4)
    with pytest.raises(UserError, match="instances_test.json"):
        load_split(root, "test")


# --- classical baseline --------------------------------------------------------------------------

def test_classical_baseline_finds_clean_drawn_shapes(tmp_path):
    from detector.classical import ClassicalDetector

    rng = np.random.default_rng(11)
    det = ClassicalDetector()
    preds, gts = [], []
    for _ in range(6):
        image, labels = toy_image(rng, 320, 240, n_max=3, size=(40, 90))
        image = cv2.GaussianBlur(image, (0, 0), 0.8)
        preds.append(det.detect(image))
        gts.append(_gt(*[[0 if s == "ellipse" else 1, *r] for s, r in labels]))
    metrics, _ = compute_metrics(preds, gts)
    assert metrics["mAP@0.5"] > 0.8, metrics


#: a contour traced round a long, nearly straight edge band of one of make train's test images (approxPolyDP, 3 px)
EDGE_BAND = [[96, 37], [94, 450], [111, 465], [140, 467], [135, 477], [139, 479], [152, 451], [189, 462], [206, 409],
             [201, 405], [208, 369], [197, 365], [191, 382], [190, 376], [182, 372], [183, 360], [173, 355], [169, 384],
             [165, 380], [160, 389], [147, 442], [136, 431], [112, 425], [110, 431], [133, 433], [147, 442], [147, 448],
             [96, 435]]


def test_classical_baseline_leaves_an_ellipse_fit_far_beyond_its_contour_undrawn(monkeypatch):
    """The algebraic ellipse fit of an edge band can be a sliver of a huge ellipse (here a 15,000 px axis for a
    443 px contour): it cannot reach min_fit, so it scores 0 and is never rasterised, and no window outgrows
    the contour's reach (such a fit once asked for a 62 GiB mask). A fit within reach is still drawn."""
    from detector import classical

    drawn = np.zeros((480, 640), np.uint8)
    cv2.drawContours(drawn, [np.array(EDGE_BAND, np.int32)], -1, 255, -1)
    contour = max(cv2.findContours(drawn, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0], key=len)
    _, _, w, h = cv2.boundingRect(contour)
    assert max(cv2.fitEllipse(contour)[1]) > 10 * np.hypot(w, h)  # the case
    windows = []
    filled = classical._filled
    monkeypatch.setattr(classical, "_filled", lambda shape, off, draw: windows.append(shape) or filled(shape, off, draw))
    shape, rbox, score = classical.ClassicalDetector()._classify(contour)
    assert shape == "rectangle" and score < 0.85 and len(windows) == 2
    assert max(windows[0]) <= 2 * max(w, h) + 8
    windows.clear()
    ring = np.zeros((240, 320), np.uint8)
    cv2.ellipse(ring, ((160, 120), (120, 70), 20), 255, 3)
    for contour in cv2.findContours(ring, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0]:
        shape, rbox, score = classical.ClassicalDetector()._classify(contour)
        assert shape == "ellipse" and score > 0.9 and len(windows) == 3


def test_weight_average_folds_each_step_with_its_decay_and_copies_counters():
    model = torch.nn.Sequential(torch.nn.Linear(2, 1), torch.nn.BatchNorm1d(1))
    average = WeightAverage(model)
    expected = model[0].weight.detach().clone()
    for step in range(1, 4):
        with torch.no_grad():
            model[0].weight.add_(1.0)
        model.train()(torch.randn(4, 2))  # moves the batch-norm statistics and counter
        average.update(model)
        d = min(MAX_DECAY, (1 + step) / (10 + step))
        expected = d * expected + (1 - d) * model[0].weight.detach()
    assert torch.allclose(average.model[0].weight, expected)
    assert not torch.allclose(average.model[0].weight, model[0].weight)  # an average, not a copy
    assert int(average.model[1].num_batches_tracked) == 3 and average.updates == 3
    assert not average.model.training and not any(p.requires_grad for p in average.model.parameters())


def test_learning_rate_follows_the_papers_two_step_schedule_after_burn_in():
    from detector.train import learning_rate

    total, lr = 300, 1e-3
    assert learning_rate(0, total, lr, burn_in=10) == pytest.approx(lr * (1 / 10) ** 4)
    assert learning_rate(9, total, lr, burn_in=10) == lr
    assert learning_rate(199, total, lr, burn_in=10) == lr
    assert learning_rate(200, total, lr, burn_in=10) == pytest.approx(lr / 10)
    assert learning_rate(299, total, lr, burn_in=0) == pytest.approx(lr / 10)


def test_the_cosine_schedule_falls_smoothly_from_the_rate_to_a_hundredth():
    from detector.train import COSINE_FINAL, learning_rate

    total, lr = 300, 1e-2
    rates = [learning_rate(i, total, lr, burn_in=10, schedule="cosine") for i in range(total + 1)]
    assert rates[0] == pytest.approx(lr * (1 / 10) ** 4, rel=1e-3)  # the same burn-in
    assert rates[9] == pytest.approx(lr, rel=1e-2)  # burn-in done, the cosine barely begun
    assert rates[150] == pytest.approx(lr * (1 + COSINE_FINAL) / 2)  # half way: the mean of both ends
    assert rates[total] == pytest.approx(lr * COSINE_FINAL) and COSINE_FINAL == 0.01
    assert all(a >= b for a, b in zip(rates[9:], rates[10:]))  # never rises after the burn-in
    assert max(abs(a - b) for a, b in zip(rates[10:], rates[11:])) < lr / 50  # no step


# --- mixing datasets -----------------------------------------------------------------------------

def test_data_specs_share_each_batch(tmp_path):
    from detector.mixing import parse_data

    synth, real, more = tmp_path / "synth", tmp_path / "real", tmp_path / "more"
    assert [(s.path, s.fraction) for s in parse_data([str(synth), f"{real}:0.3"])] == [(synth, pytest.approx(0.7)),
                                                                                     (real, 0.3)]
    assert [s.fraction for s in parse_data([str(synth), str(real), f"{more}:0.5"])] == [0.25, 0.25, 0.5]
    assert [s.fraction for s in parse_data(str(synth))] == [1.0]
    for bad, needle in (([f"{synth}:0.6", f"{real}:0.6"], "sum to 1"), ([str(synth), f"{real}:1"], "nothing"),
                        ([f"{synth}:0.5"], "0.5 unassigned"), ([f"{real}:0"], "(0, 1]"), ([f"{real}:x"], "share"),
                        ([str(real), f"{real}:0.2"], "twice")):
        with pytest.raises(UserError, match=re.escape(needle)):
            parse_data(bad)


def test_mixed_batches_draw_the_shares_of_every_batch():
    from detector.mixing import MixedBatches

    sizes, fractions = [50, 7], [0.7, 0.3]
    batches = list(MixedBatches(sizes, fractions, 8, np.random.default_rng(3)))
    assert len(batches) == 8 and [len(b) for b in batches] == [8] * 7 + [1]  # 57 images an epoch
    from_real = [sum(i >= 50 for i in b) for b in batches[:-1]]
    assert set(from_real) <= {2, 3} and abs(sum(from_real) - 0.3 * 56) <= 1  # 2.4 a batch
    real = [i for b in batches for i in b if i >= 50]
    assert sorted(real[:7]) == list(range(50, 57))  # the small set: every image before any repeat
    synth = [i for b in batches for i in b if i < 50]
    assert len(set(synth)) == len(synth)  # the large one: no repeat within the epoch
    # One dataset: exactly one pass, in the order default_rng([seed, epoch]).permutation draws.
    single = [i for b in MixedBatches([20], [1.0], 6, np.random.default_rng([0, 2])) for i in b]
    assert single == np.random.default_rng([0, 2]).permutation(20).tolist()
