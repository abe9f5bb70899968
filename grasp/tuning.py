"""``synthgen grasp tune``: the detector's score threshold per shape for grasping, chosen on tuning seeds.

Honest thresholds: the scenes the thresholds are chosen on are the protocol's own scenes (every
single-object placement and every clutter group, drawn exactly as ``grasp eval --seed S`` draws them)
for the tuning seeds (default ``TUNING_SEEDS``), and ``grasp eval`` refuses a seed that was tuned on;
the report names both. What is tuned: per shape, the score threshold at which the faces seen in a look
(:func:`grasp.perception.group_detections` over its 10 frames) best match the oracle's labels of the
same frames -- the highest F1, a seen face matching a label of its shape at rbox IoU >= ``MATCH_IOU``
(ties go to the higher threshold). Nothing moves: each scene is looked at once, so a tuning seed costs
far less than a seed of the protocol (about a minute against an hour, measured once on 2026-12-15 on the
2-core dev machine, not a bench figure). The result, ``OUT/tuning.json``, records the checkpoint it
belongs to; evaluating another checkpoint asks for a new tuning.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from grasp.cell import Cell
from grasp.perception import DETECT_THREADS, Label, capture_stream, group_detections, oracle_labels
from grasp.scenery import Scenery
from grasp.trials import clutter_seed, populate, protocol_objects, protocol_plan, single_seed
from synthgen import atomic
from synthgen.errors import UserError
from synthgen.geometry import shape_iou_matrix
from synthgen.progress import progress

TUNING_SEEDS = (1000, 1001)
CANDIDATES = tuple(float(t) for t in np.round(np.arange(0.02, 0.81, 0.02), 2))
MATCH_IOU = 0.5
SHAPES = ("ellipse", "rectangle")


def weights_key(weights: Path) -> str:
    """Which checkpoint (path, size, modification time): records and tunings made with another are stale."""
    stat = weights.stat()
    return f"{weights.resolve()}:{stat.st_size}:{int(stat.st_mtime)}"


def matches(seen: list, labels: list[Label], shape: str) -> tuple[int, int, int]:
    """(true positives, false positives, misses) of the seen faces of ``shape`` against the labels."""
    s = [f for f in seen if f.shape == shape]
    g = [lab for lab in labels if lab.shape == shape]
    if not s or not g:
        return 0, len(s), len(g)
    iou = shape_iou_matrix(np.array([f.rbox for f in s]), np.array([lab.rbox for lab in g]), shape).numpy()
    rows, cols = linear_sum_assignment(-iou)
    tp = int(np.sum(iou[rows, cols] >= MATCH_IOU))
    return tp, len(s) - tp, len(g) - tp


def best_threshold(counts: dict[float, np.ndarray]) -> tuple[float, float]:
    """(threshold, F1) with the highest F1 over ``counts`` (threshold -> [tp, fp, fn]); ties: the higher."""
    def f1(c):
        tp, fp, fn = c
        return 2 * tp / (2 * tp + fp + fn) if tp else 0.0

    t = max(counts, key=lambda t: (f1(counts[t]), t))
    return t, f1(counts[t])


def tune(weights: str | Path, library: str | Path = "meshes", out: str | Path = "runs/grasp",
         seeds: tuple[int, ...] = TUNING_SEEDS, quick: bool = False, backgrounds: str | Path | None = None) -> dict:
    """Choose the thresholds on the scenes of ``seeds`` (with the scenery ``grasp eval --backgrounds`` would
    draw); write and return ``OUT/tuning.json``'s content."""
    from detector.detect import load, torch_threads

    weights = Path(weights)
    if not weights.is_file():
        raise UserError(f"--weights {weights}: no detector checkpoint there; train one with `make cell-train`")
    if not seeds:
        raise UserError("--seed: give at least one tuning seed")
    scenery = Scenery.make(backgrounds)
    cell = Cell()
    try:
        with torch_threads(DETECT_THREADS):
            model = load(weights, device="auto")
            objects, _ = protocol_objects(Path(library), cell.gripper.stroke)
            by_name = {o.name: o for o in objects}
            scenes = []
            for seed in seeds:
                plan = protocol_plan(objects, seed, quick)
                scenes += [(single_seed(seed, name, k), [name], False) for name, k in plan.single]
                scenes += [(clutter_seed(seed, i), names, True) for i, (_, names) in enumerate(plan.clutter)]
            counts = {shape: {t: np.zeros(3, int) for t in CANDIDATES} for shape in SHAPES}
            floor = min(CANDIDATES)
            for trial_seed, names, clutter in progress(scenes, total=len(scenes), desc="grasp tune", unit="look"):
                rng = np.random.default_rng(trial_seed)
                populate(cell, [by_name[n] for n in names], rng, clutter, scenery)
                stream = capture_stream(cell, "none", rng)  # the first look of the trial, as eval makes it
                truth = list(oracle_labels(cell, stream.truth).values())
                found = [[Label(d.shape, np.asarray(d.rbox, float), float(d.score))
                          for d in model.detect(bgr, conf=floor)] for bgr in stream.colour_bgr]
                for shape in SHAPES:
                    for t in CANDIDATES:
                        seen = group_detections([[d for d in f if d.shape == shape and d.score >= t] for f in found])
                        counts[shape][t] += matches(seen, truth, shape)
    finally:
        cell.close()
    result = {"weights": weights_key(weights), "tuning_seeds": list(seeds), "quick": quick, "looks": len(scenes),
              "scenery": scenery.describe(),
              "match_iou": MATCH_IOU, "conf": {}, "f1": {}, "counts": {}}
    for shape in SHAPES:
        t, f1 = best_threshold(counts[shape])
        result["conf"][shape], result["f1"][shape] = t, round(f1, 4)
        result["counts"][shape] = dict(zip(("tp", "fp", "fn"), (int(x) for x in counts[shape][t])))
    atomic.write_json(Path(out) / "tuning.json", result)
    return result


def load_tuning(path: Path, weights: Path, seed: int, scenery: Scenery | None = None) -> dict:
    """The tuning made for ``weights``, checked: it exists, belongs to them, was made in the same scenery,
    and ``seed`` is not a tuning seed."""
    import json

    hint = f"run `synthgen grasp tune --weights {weights} --out {path.parent}` first"
    if not path.is_file():
        raise UserError(f"no detector thresholds at {path}: {hint}")
    tuning = json.loads(path.read_text())
    if tuning.get("weights") != weights_key(weights):
        raise UserError(f"{path} was tuned for another checkpoint ({tuning.get('weights', '?').split(':')[0]}); {hint}")
    if scenery is not None and tuning.get("scenery") != scenery.describe():
        raise UserError(f"{path} was tuned with other table photos or distractors; run `synthgen grasp tune` "
                        "with the same --backgrounds as the evaluation")
    if seed in tuning["tuning_seeds"]:
        raise UserError(f"--seed {seed} is one of the tuning seeds {tuning['tuning_seeds']} of {path}: evaluate on "
                        "another seed, so that no threshold is chosen on the trials it is judged on")
    return tuning
