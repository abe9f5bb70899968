"""Evaluation with rotated IoU: mAP@0.5, mAP@0.5:0.95, AP per class, centre and angle errors, FPS.

Matching follows COCO: per class, detections of all images in descending score; each takes the
unmatched ground truth of its image with the highest IoU if that IoU reaches the threshold (a true
positive), else it is a false positive -- unless it reaches the threshold with a label flagged ignore
(COCO's ``iscrowd``, DOTA's ``difficult``), when it is left out of the count altogether. An ignored label
is no ground truth either: missing it costs no recall. It absorbs any number of detections. IoU is the rotated-rectangle IoU for rectangles and the
ellipse IoU for ellipses (:mod:`synthgen.geometry`). AP is the area under the precision envelope
(all-point interpolation, VOC 2010+); mAP@0.5:0.95 averages AP over IoU 0.50, 0.55, ..., 0.95; mAP is
the mean over the classes present in the ground truth.

Centre error (px) and angle error (deg) are means over the true positives at IoU 0.5; the angle error
counts only shapes whose angle means something (not circles) and is taken modulo the shape's
symmetry period (90 deg for squares) -- :func:`synthgen.geometry.angle_period`. FPS is images per
second of ``detector.detect`` at batch 1: letterbox, forward, decoding and NMS.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from detector.data import load_split, read_image
from detector.detect import Detection, load
from detector.model import CLASS_NAMES
from detector.plots import line_chart
from synthgen.pictures import write_png
from synthgen.atomic import write_json
from synthgen.errors import UserError, output_folder
from synthgen.geometry import angle_diff_deg, angle_period, shape_iou_matrix
from synthgen.progress import progress

IOU_THRESHOLDS = tuple(np.round(np.arange(0.5, 0.951, 0.05), 2))


def iou_matrix(shape: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of rboxes ``a`` with ``b`` as shapes of kind ``shape``."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    return shape_iou_matrix(np.asarray(a, np.float64), np.asarray(b, np.float64), shape).numpy()


def average_precision(tp: np.ndarray, n_gt: int) -> tuple[float, np.ndarray, np.ndarray]:
    """AP (all-point) from TP flags of detections in descending score; also precision and recall."""
    if n_gt == 0:
        return float("nan"), np.zeros(0), np.zeros(0)
    tp = np.asarray(tp, dtype=np.float64)
    ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1e-12)
    r = np.concatenate([[0.0], recall, [recall[-1] if len(recall) else 0.0]])
    p = np.concatenate([[1.0], precision, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    return float(np.sum((r[1:] - r[:-1]) * p[1:])), precision, recall


def _match_class(shape: str, dets: list[tuple[int, np.ndarray, float]], gts: list[np.ndarray],
                 ignored: list[np.ndarray]):
    """For detections (image, rbox, score) sorted by score: TP flags (T, D) per IoU threshold, flags (T, D)
    of detections left out (matched to an ignored label ``ignored[img]``), and the matched gt index at
    IoU 0.5 (-1 if none)."""
    order = np.argsort([-d[2] for d in dets], kind="stable")
    dets = [dets[i] for i in order]
    by_image: dict[int, list[int]] = {}
    for j, (img, _, _) in enumerate(dets):
        by_image.setdefault(img, []).append(j)
    ious = {img: iou_matrix(shape, np.array([dets[j][1] for j in js]), gts[img]) for img, js in by_image.items()}
    row = {j: (img, k) for img, js in by_image.items() for k, j in enumerate(js)}
    tp = np.zeros((len(IOU_THRESHOLDS), len(dets)))
    left_out = np.zeros((len(IOU_THRESHOLDS), len(dets)), bool)
    matched_gt = np.full(len(dets), -1)
    for t, thr in enumerate(IOU_THRESHOLDS):
        taken = {img: np.zeros(len(g), bool) for img, g in enumerate(gts)}
        for j in range(len(dets)):
            img, k = row[j]
            if not len(gts[img]):
                continue
            iou = np.where(taken[img] | ignored[img], -1.0, ious[img][k])
            if iou.max() >= thr:
                g = int(iou.argmax())
                taken[img][g] = True
                tp[t, j] = 1
                if t == 0:
                    matched_gt[j] = g
            elif np.where(ignored[img], ious[img][k], -1.0).max() >= thr:
                left_out[t, j] = True
    return dets, tp, left_out, matched_gt


def compute_metrics(predictions: list[list[Detection]], ground_truth: list[np.ndarray],
                    class_names=CLASS_NAMES) -> tuple[dict, dict]:
    """Metrics for detections per image against labels per image ``(N, 6) [class, cx, cy, w, h, angle]``,
    or ``(N, 7)`` with an ignore flag last (:attr:`detector.data.ImageRecord.targets`).

    Returns (metrics without fps, PR curves at IoU 0.5 per class as (recall, precision)).
    """
    per_class, curves = {}, {}
    all_centre, all_angle = [], []
    for c, name in enumerate(class_names):
        of_class = [g[g[:, 0] == c] for g in ground_truth]
        gts = [g[:, 1:6] for g in of_class]
        ignored = [g[:, 6] > 0 if g.shape[1] > 6 else np.zeros(len(g), bool) for g in of_class]
        dets = [(i, d.rbox, d.score) for i, ds in enumerate(predictions) for d in ds if d.shape == name]
        n_gt = sum(int((~ig).sum()) for ig in ignored)
        dets, tp, left_out, matched = _match_class(name, dets, gts, ignored)
        aps = [average_precision(tp[t][~left_out[t]], n_gt)[0] for t in range(len(IOU_THRESHOLDS))]
        _, precision, recall = average_precision(tp[0][~left_out[0]], n_gt)
        curves[name] = (recall, precision)
        centre, angle = [], []
        for j in np.nonzero(matched >= 0)[0]:
            img, rbox, _ = dets[j]
            gt = gts[img][matched[j]]
            centre.append(float(np.hypot(*(rbox[:2] - gt[:2]))))
            period = float(angle_period(name, gt[2], gt[3]))
            if period > 0:
                angle.append(abs(float(angle_diff_deg(rbox[4], gt[4], period))))
        all_centre += centre
        all_angle += angle
        per_class[name] = {"AP@0.5": _num(aps[0]), "AP@0.5:0.95": _num(np.mean(aps)) if n_gt else None,
                           "n_gt": n_gt, "n_det": len(dets), "centre_error_px": _mean(centre),
                           "angle_error_deg": _mean(angle)}
    present = [v for v in per_class.values() if v["n_gt"]]
    metrics = {"mAP@0.5": _mean([v["AP@0.5"] for v in present]),
               "mAP@0.5:0.95": _mean([v["AP@0.5:0.95"] for v in present]),
               "per_class": per_class, "centre_error_px": _mean(all_centre), "angle_error_deg": _mean(all_angle)}
    return metrics, curves


def _num(x) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def _mean(xs) -> float | None:
    return float(np.mean(xs)) if len(xs) else None


def run_detector(detector, records, desc: str = "eval") -> tuple[list[list[Detection]], float]:
    """Detections for every record's image, and images/s of ``detect`` alone (batch 1)."""
    predictions, seconds = [], 0.0
    for rec in progress(records, total=len(records), desc=desc, unit="img"):
        image = read_image(rec.path)
        t0 = time.perf_counter()
        predictions.append(detector.detect(image))
        seconds += time.perf_counter() - t0
    return predictions, len(records) / max(seconds, 1e-9)


def pr_chart(curves: dict, metrics: dict, title: str) -> np.ndarray:
    """The precision-recall curves at IoU 0.5, one per class, AP in the legend."""
    series = {f"{name} AP {metrics['per_class'][name]['AP@0.5'] or 0:.3f}": (r, p)
              for name, (r, p) in curves.items() if len(r)}
    return line_chart(series, title, "recall", "precision", xlim=(0, 1), ylim=(0, 1.02))


def evaluate(weights: str | Path, data: str | Path, split: str = "test", out: str | Path = "runs/eval",
             device: str = "auto", conf: float = 0.01) -> dict:
    """Evaluate a checkpoint (or ``"classical"``) on ``DATA``'s split; write ``eval.json`` and ``pr.png``."""
    out = output_folder(out)
    records = load_split(data, split)
    if not records:
        raise UserError(f"{data}: the {split} split holds no images, so there is nothing to evaluate: pass another "
                        f"--split, or render the dataset with a {split} share (e.g. --split 0.8:0.1:0.1)")
    detector = load(weights, device, conf=conf)
    predictions, fps = run_detector(detector, records, desc=f"eval {detector.name}")
    metrics, curves = compute_metrics(predictions, [r.targets for r in records])
    metrics["fps"] = fps
    write_json(out / "eval.json", metrics)
    write_png(out / "pr.png", pr_chart(curves, metrics, f"{detector.name} on {Path(data).name}/{split} (IoU 0.5)"))
    return metrics


def format_table(results: dict[str, dict]) -> str:
    """A plain-text table, one row per detector, of the headline figures."""
    cols = ["detector", "mAP@0.5", "mAP@0.5:0.95", *(f"AP50 {n}" for n in CLASS_NAMES), "centre px", "angle deg",
            "FPS"]
    rows = [cols]
    for name, m in results.items():
        f = lambda x, spec=".3f": "-" if x is None else format(x, spec)  # noqa: E731
        rows.append([name, f(m["mAP@0.5"]), f(m["mAP@0.5:0.95"]),
                     *(f(m["per_class"][n]["AP@0.5"]) for n in CLASS_NAMES),
                     f(m["centre_error_px"], ".2f"), f(m["angle_error_deg"], ".2f"), f(m["fps"], ".1f")])
    widths = [max(len(r[i]) for r in rows) for i in range(len(cols))]
    lines = [" | ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "-|-".join("-" * w for w in widths))
    return "\n".join(lines)
