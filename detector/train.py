"""Training: SGD with momentum on the paper's schedule, for a time budget or a number of epochs;
a checkpoint every epoch, resumable, logged.

Schedule (``lr_schedule``): ``step``, the paper's, is learning rate ``lr`` for the first two thirds of all
iterations, then ``lr / 10``; ``cosine`` falls from ``lr`` to ``lr / 100`` along half a cosine, as the
YOLOv5 and YOLOv8 recipes do.
Four departures from the paper's settings are the defaults. Three were measured: ``lr`` 1e-2 at batch 8
(from scratch in a half-hour budget the paper's 1e-3 lags: cpu preset, 300 rendered images at 256, 10 epochs:
training loss 27.9 at 1e-3 vs 19.2 at 1e-2; the default batch is 16 now, at twice the rate: :func:`default_lr`),
``positive_iou`` 0.35 (several responsible anchors per label,
:mod:`detector.loss`: about 7, against about 4 at 0.5, which it beat in 40 minutes by 0.06-0.08 mAP@0.5 on
a held-out set that had no part in the choice, two seeds) and ``anchor_fit`` (their confidence targets graded
by their anchors' fit: in 40 minutes 0.029-0.070 mAP@0.5 above targets of 1 on six held-out sets of the demo
objects at seed 0; on the user path's scans a tie at seed 0 and 0.086-0.122 above on five sets at seed 1).
The fourth, ``box_loss`` ``probiou``, is YOLOv8-OBB's: in 40 minutes (seed 0, mean of five held-out sets)
it scored mAP@0.5 0.451 vs 0.444 for the paper's terms and mAP@0.5:0.95 0.193 vs 0.177, both inside the
spread of three seeds. Darknet's burn-in ramps the rate as (i / burn_in)^4 over the first iterations --
from scratch and with ~10^4 anchors per image, the first SGD steps are otherwise large enough to blow up
the batch-norm statistics. Validation and the checkpoints keep the running average of the weights
(:mod:`detector.ema`; ``average``). Measured against the alternatives in one CPU budget
(``bench/ABLATION.md``): SGD beat AdamW, the step schedule beat the cosine, and the average did not lose
to the latest weights.

How long: ``budget`` seconds of wall-clock time (the default, :data:`DEFAULT_BUDGET_S`), or ``epochs``,
which wins when given. A budget run times its first steps (:data:`PROBE_STEPS`), sets its number of
iterations to what fits the budget, and re-plans after every step from its recent pace (the last
:data:`PACE_STEPS`) and at every epoch's end -- then counting the validation's time too -- until the rate
decays, so warm-up (at most :data:`WARMUP_SHARE` of the iterations) and decay fall where the budget puts
them even when the machine's load changes (a plan fixed from the first steps, timed while other work ran,
once decayed the rate a third of the way into the budget). It stops early, keeping its checkpoints, if the
clock runs out first (the final validation included). The clock counts everything ``train`` does, set-up included; a resumed
run has the budget's remaining time (the checkpoint records the seconds spent). A budget run's length
depends on the machine's speed, so only an ``epochs`` run is reproducible to the bit.

Several datasets train together (``--data SYNTH --data REAL:0.3``): each batch draws its shares from
them (:mod:`detector.mixing`), anchors fit all their labels, and validation pools their ``val`` splits.
Under ``torchrun`` several processes share each batch (:mod:`detector.ddp`); the checkpoints are the same.

Every epoch ends with validation (mAP on the dataset's ``val`` split when it has one) and writes, into
``OUT``: ``last.pt`` (weights, config, anchors, class names, optimizer state, history and schedule:
everything ``--resume`` and :func:`detector.load` need), ``best.pt`` (the best validation mAP@0.5 so far;
lowest training loss when there is no val split), ``log.csv`` and ``curves.png`` (loss and mAP per epoch).
Epoch e visits the training images in the order ``default_rng([seed, e])`` draws and augments image i
(of the datasets' train splits, concatenated) from ``default_rng([seed, e, i])``: a resumed run continues
exactly as an uninterrupted one would.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from detector import ddp
from detector.anchors import fit_anchors
from detector.data import Augmentation, RboxDataset, canvas_label_sizes, collate, load_split, training_canvas
from detector.detect import Detector, half_precision, load_checkpoint, resolve_device
from detector.ema import WeightAverage
from detector.evaluate import compute_metrics, run_detector
from detector.loss import ANGLE_LOSSES, BOX_LOSSES, detection_loss
from detector.mixing import MixedBatches, parse_data
from detector.model import CLASS_NAMES, ModelConfig, RotatedDetector, preset_config
from detector.plots import line_chart
from synthgen.pictures import write_png
from synthgen.atomic import atomic_path, write_text
from synthgen.errors import UserError, output_folder
from synthgen.progress import progress

DEFAULT_BUDGET_S = 40 * 60  # the cpu preset on 3,000 images finishes within 45 minutes on 2 cores
DEFAULT_BATCH = 16
LR_PER_IMAGE = 1.25e-3  # the default rate is this times the batch: 2e-2 at 16, the 1e-2 measured at 8 (linear scaling)
PROBE_STEPS = 10  # a budget run sets its length once it has timed this many steps
PACE_STEPS = 50  # ... and re-plans from the mean time of this many latest steps
WARMUP_SHARE = 0.15  # a budget run's burn-in takes at most this share of its iterations

OPTIMIZERS = ("sgd", "adamw")
LOG_FIELDS = ("epoch", "iterations", "lr", "loss", "centre", "size", "angle", "box", "obj", "noobj", "cls",
              "val_mAP@0.5", "val_mAP@0.5:0.95", "seconds")


SCHEDULES = ("step", "cosine")
COSINE_FINAL = 0.01  # the cosine schedule ends at this share of ``lr`` (YOLOv5's and YOLOv8's lrf)


def learning_rate(iteration: int, total: int, lr: float, burn_in: int, schedule: str = "step") -> float:
    """After a quartic burn-in: the paper's ``step`` schedule (``lr`` for 2/3 of ``total``, then ``lr / 10``),
    or ``cosine`` from ``lr`` down to ``COSINE_FINAL * lr`` at ``total``."""
    if schedule == "cosine":
        base = lr * (COSINE_FINAL + (1 - COSINE_FINAL) * 0.5 * (1 + math.cos(math.pi * min(1.0, iteration / total))))
    else:
        base = lr if iteration < (2 * total) // 3 else lr / 10
    return base * min(1.0, ((iteration + 1) / burn_in) ** 4) if burn_in > 0 else base


def parse_duration(text: str) -> float:
    """Seconds in a duration such as ``90s``, ``30m``, ``1.5h`` or ``1h30m``."""
    number = r"(\d+(?:\.\d*)?|\.\d+)"
    match = re.fullmatch(rf"(?:{number}h)?(?:{number}m)?(?:{number}s)?", text.strip())
    seconds = sum(float(v) * k for v, k in zip(match.groups(), (3600, 60, 1)) if v) if match else 0.0
    if seconds <= 0:
        raise UserError(f"--budget {text!r}: give a positive duration such as 90s, 30m, 1.5h or 1h30m")
    return seconds


class Plan:
    """A run's length in iterations and, for a budget run, its clock (module docstring).

    ``total`` is fixed for an epochs run; a budget run has none until it has timed :data:`PROBE_STEPS`
    steps, and re-plans after each step and at each epoch's end until its rate decays. Under torchrun
    process 0's clock decides for all (:meth:`go_on`).
    """

    def __init__(self, total: int | None, budget_s: float | None, spent_s: float, burn_in: int, started: float,
                 step_s: float | None = None, end_s: float = 0.0, schedule: str = "step"):
        self.total, self.budget_s, self.burn_in, self.schedule = total, budget_s, burn_in, schedule
        self.deadline = math.inf if budget_s is None else started + budget_s - spent_s
        self.step_s = [] if step_s is None else [step_s]  # wall time of each timed step (a resumed run: the mean)
        self.end_s = end_s  # wall time of the last epoch's end: validation, checkpoints, log

    def rate(self, iteration: int, lr: float) -> float:
        """The learning rate of ``iteration``; a budget run's burn-in is at most WARMUP_SHARE of its steps."""
        if self.total is None:
            return learning_rate(iteration, sys.maxsize, lr, self.burn_in, self.schedule)
        burn_in = self.burn_in if self.budget_s is None else min(self.burn_in, int(WARMUP_SHARE * self.total))
        return learning_rate(iteration, self.total, lr, burn_in, self.schedule)

    def timed(self, seconds: float, done: int, steps_per_epoch: int) -> None:
        """Record a step's wall time; a budget run (re-)plans its length once it has timed enough."""
        self.step_s.append(seconds)
        if len(self.step_s) >= PROBE_STEPS:
            self.replan(done, steps_per_epoch)

    def replan(self, done: int, steps_per_epoch: int) -> None:
        """Fit a budget run's total to the time left (each epoch's end costing ``end_s``), while its
        rate has not decayed yet (so a re-plan never brings the full rate back)."""
        if self.budget_s is None or not self.step_s or (self.total is not None and done >= (2 * self.total) // 3):
            return
        step = float(np.mean(self.step_s[-PACE_STEPS:]))
        left = self.deadline - time.perf_counter() - self.end_s  # the final epoch's end must fit too
        self.total = done + max(0, int(left / (step + self.end_s / steps_per_epoch)))

    def late(self, done: int) -> None:
        """End the run at ``done`` when no further step and epoch's end fit in the time left."""
        step = float(np.mean(self.step_s[-PACE_STEPS:])) if self.step_s else 0.0
        if time.perf_counter() + step + self.end_s > self.deadline:
            self.total = done

    def go_on(self, done: int) -> bool:
        """Whether to take iteration ``done`` (process 0's answer in every process): not past ``total``
        and, for a budget run, in time (:meth:`late`)."""
        self.late(done)
        (total,) = ddp.agree([-1 if self.total is None else self.total])
        self.total = None if total < 0 else total
        return self.total is None or done < self.total

    def state(self, started: float, spent_s: float) -> dict:
        """What a resumed run needs to keep its budget (and, in time, to know it is done)."""
        return {"budget_s": self.budget_s, "total": self.total, "spent_s": spent_s + time.perf_counter() - started,
                "step_s": float(np.mean(self.step_s[-PACE_STEPS:])) if self.step_s else None, "end_s": self.end_s}


HEAD_RESIDUALS = ("fused", "neck")
RESUME_FLAGS = ("preset", "angle_loss", "positive_iou", "optimizer", "average", "neighbour_cells", "iou_objectness",
                "anchor_fit", "rect", "head_residual", "lr_schedule", "box_loss", "mosaic",
                "width")  # what a resumed run may not change
OLD_RUN_FLAGS = {"positive_iou": None, "optimizer": "sgd", "average": False, "neighbour_cells": False,
                 "iou_objectness": False, "anchor_fit": False, "rect": False, "head_residual": None,
                 "lr_schedule": "step", "box_loss": "terms", "mosaic": 0.0, "width": None}  # what runs from before a flag existed did


def flag_words(flags: dict) -> str:
    """``RESUME_FLAGS`` as typed: ``--preset cpu ... --no-ema --rect``."""
    switch = {"average": "ema", "neighbour_cells": "neighbour-cells", "iou_objectness": "iou-objectness",
              "anchor_fit": "anchor-fit", "rect": "rect"}
    words = []
    for key in RESUME_FLAGS:
        value = flags.get(key)
        if key in switch:
            words.append(f"--{'' if value else 'no-'}{switch[key]}")
        elif value is not None or key not in ("head_residual", "width"):  # not given: the preset's
            words.append(f"--{key.replace('_', '-')} {value}")
    return " ".join(words)


def default_lr(batch: int) -> float:
    """The starting rate when none is given: :data:`LR_PER_IMAGE` per image of the batch, so that a step's
    average gradient moves the weights as far per image seen at any batch size (Goyal et al.'s linear rule)."""
    return LR_PER_IMAGE * batch


def check_flags(preset: str, img: int | None, epochs: int | None, budget: float | None, batch: int,
                lr: float | None,
                optimizer: str, angle_loss: str, positive_iou: float | None, head_residual: str | None, box_loss: str,
                lr_schedule: str, mosaic: float, width: float | None, workers: int | None) -> None:
    """A UserError for the first flag of :func:`train` out of its range, before anything is written (the CLI
    checks them before it renders a run's fresh images)."""
    preset_config(preset, img)  # --img a multiple of 32
    if optimizer not in OPTIMIZERS:
        raise UserError(f"--optimizer {optimizer!r}: choose one of {', '.join(OPTIMIZERS)}")
    if angle_loss not in ANGLE_LOSSES:
        raise UserError(f"--angle-loss {angle_loss!r}: choose one of {', '.join(ANGLE_LOSSES)}")
    if (epochs is not None and epochs < 1) or batch < 1 or (budget is not None and budget <= 0):
        raise UserError(f"--epochs {epochs}, --budget {budget} s and --batch {batch} must be positive")
    if lr is not None and not lr > 0:
        raise UserError(f"--lr {lr:g} must be a positive learning rate, e.g. 1e-3")
    if positive_iou is not None and not positive_iou > 0:
        raise UserError(f"--positive-iou {positive_iou:g} must be positive: an IoU in (0, 1], or above 1 for the "
                        "paper's single best anchor only")
    if head_residual not in (None, *HEAD_RESIDUALS):
        raise UserError(f"--head-residual {head_residual!r}: choose one of {', '.join(HEAD_RESIDUALS)}")
    if box_loss not in BOX_LOSSES:
        raise UserError(f"--box-loss {box_loss!r}: choose one of {', '.join(BOX_LOSSES)}")
    if angle_loss == "paper" and box_loss == "probiou":
        raise UserError("--angle-loss paper is a term of --box-loss terms, and ProbIoU has none: add --box-loss terms")
    if lr_schedule not in SCHEDULES:
        raise UserError(f"--lr-schedule {lr_schedule!r}: choose one of {', '.join(SCHEDULES)}")
    if not 0 <= mosaic <= 1:
        raise UserError(f"--mosaic {mosaic:g} must be a chance between 0 and 1, e.g. 0.5")
    if width is not None and not 0 < width <= 2:
        raise UserError(f"--width {width:g} must be a channel multiplier in (0, 2], e.g. 0.25")
    if workers is not None and workers < 0:
        raise UserError(f"--workers {workers} must be 0 (load in this process) or more")


def check_run_folder(out: Path, resume: bool) -> Path:
    """``OUT/last.pt``; a UserError when ``OUT`` already holds a run that is not to be resumed."""
    last = Path(out) / "last.pt"
    if last.exists() and not resume:
        raise UserError(f"{out} already holds a training run; pass --resume to continue it or choose another --out")
    return last


def save_checkpoint(path: Path, state: dict) -> None:
    """``torch.save`` atomically (a killed run never leaves a truncated checkpoint)."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def validate(model: RotatedDetector, records, device, rect: bool) -> dict | None:
    """mAP of the model as it stands on ``records`` (eval mode, low confidence threshold), each image on
    the square canvas or, with ``rect``, on its fitted rectangle. Several training processes each score a
    share of the images with process 0's weights; process 0 gets the mAP, the others ``None``."""
    was_training = model.training
    ddp.same_weights(model)
    detector = Detector(model, CLASS_NAMES, device, conf=0.01, rect=rect)
    predictions, _ = run_detector(detector, ddp.share(records), desc="val")
    model.train(was_training)
    predictions = ddp.gather_shares(predictions, len(records))
    return None if predictions is None else compute_metrics(predictions, [r.targets for r in records])[0]


def _write_log(out: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, LOG_FIELDS)
    writer.writeheader()
    writer.writerows({k: row.get(k) for k in LOG_FIELDS} for row in history)
    write_text(out / "log.csv", buf.getvalue())
    epochs = [h["epoch"] for h in history]
    loss = line_chart({"train loss": (epochs, [h["loss"] for h in history])}, "training loss", "epoch", "loss")
    val = [(h["val_mAP@0.5"], h["val_mAP@0.5:0.95"]) for h in history]
    maps = line_chart({"val mAP@0.5": (epochs, [np.nan if v[0] is None else v[0] for v in val]),
                       "val mAP@0.5:0.95": (epochs, [np.nan if v[1] is None else v[1] for v in val])},
                      "validation mAP", "epoch", "mAP", ylim=(0, 1.02))
    write_png(out / "curves.png", np.vstack([loss, maps]))


def train(data, preset: str = "cpu", out: str | Path = "runs/train", epochs: int | None = None,
          budget: float | None = None, batch: int = DEFAULT_BATCH, img: int | None = None, device: str = "auto",
          resume: bool = False, seed: int = 0, lr: float | None = None, momentum: float = 0.9,
          weight_decay: float = 5e-4,
          angle_loss: str = "periodic", burn_in: int = 200, workers: int | None = None, augment: bool = True,
          positive_iou: float | None = 0.35, optimizer: str = "sgd", average: bool = True,
          neighbour_cells: bool = False, iou_objectness: bool = False, anchor_fit: bool = True, rect: bool = True,
          head_residual: str | None = None, lr_schedule: str = "step", box_loss: str = "probiou",
          mosaic: float = 0.0, width: float | None = None, mixed_precision: bool = True, setup_s: float = 0.0) -> dict:
    """Train a detector on ``data``'s train split; returns the summary of the last epoch.

    ``data``: a dataset folder, or a list of ``FOLDER[:FRACTION]`` to mix (:func:`detector.mixing.parse_data`).
    ``epochs`` (wins when given) or ``budget`` seconds (default :data:`DEFAULT_BUDGET_S`): how long.
    ``lr``: the starting rate; by default :func:`default_lr` of ``batch``.
    ``resume``: continue the run in ``OUT`` from its ``last.pt`` (starting fresh when there is none), with
    its own budget's remaining time unless ``epochs`` is given.
    Without it, an ``OUT`` that already holds a run is refused rather than overwritten.
    ``optimizer``: ``sgd`` (momentum, Nesterov) or ``adamw`` (decoupled weight decay).
    ``average``: validate and keep the running average of the weights (:mod:`detector.ema`).
    ``neighbour_cells``: a cell margin of 0.5, so that three cells answer for each label; ``iou_objectness``:
    the confidence target of a responsible predictor is its box's IoU with the label; ``anchor_fit``: its
    anchor's fit to the label relative to the label's best anchor (:mod:`detector.loss`).
    ``rect``: train (and validate) on the rectangular canvas that fits the images (:func:`detector.data.
    training_canvas`), not the square. ``head_residual``: ``fused`` (the paper's) or ``neck`` width for the
    head's residual block (:mod:`detector.mrf`); by default the preset's. ``lr_schedule``: ``step`` or
    ``cosine`` (module docstring). ``box_loss``: ``terms`` or ``probiou`` (:mod:`detector.loss`).
    ``mosaic``: the chance that a training item is a mosaic of four images (:func:`detector.data.mosaic`).
    ``width``: the backbone's channel multiplier instead of the preset's (:mod:`detector.darknet53`).
    ``mixed_precision``: run the network in the device's fast half precision where it has one
    (:func:`detector.detect.half_precision`); the weights, the loss and the optimiser stay fp32.
    ``setup_s``: seconds the run spent before this call (rendering its fresh images, :mod:`detector.fresh`),
    counted against the budget.
    """
    started = time.perf_counter()
    out = output_folder(out)
    lr = default_lr(batch) if lr is None else lr
    check_flags(preset=preset, img=img, epochs=epochs, budget=budget, batch=batch, lr=lr, optimizer=optimizer,
                angle_loss=angle_loss, positive_iou=positive_iou, head_residual=head_residual, box_loss=box_loss,
                lr_schedule=lr_schedule, mosaic=mosaic, width=width, workers=workers)
    sources = parse_data(data)
    records, sizes, val_records = [], [], []
    for source in sources:
        train_records = load_split(source.path, "train")
        if not train_records:
            raise UserError(f"{source.path}: the train split has no images; render or import more, or change --split")
        records += train_records
        sizes.append(len(train_records))
        if (source.path / "annotations" / "instances_val.json").is_file():
            val_records += load_split(source.path, "val")
    if not sum(int((r.targets[:, 6] == 0).sum()) for r in records):
        raise UserError(f"{', '.join(str(s.path) for s in sources)}: the train split has no labelled images; "
                        "render more images or change --split")
    if not any(len(r.labels) for r in val_records):
        val_records = []  # nothing to score against: best.pt then follows the training loss
    dev = resolve_device(device)
    rank, world = ddp.start(dev)
    ddp.check_share(batch, world)
    given_flags = {"preset": preset, "angle_loss": angle_loss, "positive_iou": positive_iou, "optimizer": optimizer,
                   "average": average, "neighbour_cells": neighbour_cells, "iou_objectness": iou_objectness,
                   "anchor_fit": anchor_fit, "rect": rect, "head_residual": head_residual, "lr_schedule": lr_schedule,
                   "box_loss": box_loss, "mosaic": mosaic, "width": width}
    last = check_run_folder(out, resume)

    if resume and last.exists():
        ckpt = load_checkpoint(last, "cpu")
        config = ModelConfig.from_json(ckpt["config"])
        stored = ckpt["args"]
        kept_flags = {**OLD_RUN_FLAGS, **{k: stored[k] for k in RESUME_FLAGS if k in stored}}
        if kept_flags != given_flags:
            raise UserError(f"{last} was trained with {flag_words(kept_flags)}; resume with the same flags or choose "
                            "another --out")
        anchors = torch.as_tensor(ckpt["anchors"])
    else:
        ckpt = None
        config = replace(preset_config(preset, img), cell_margin=0.5 if neighbour_cells else 0.0)
        if head_residual is not None:
            config = replace(config, fused_residual=head_residual == "fused")
        if width is not None:
            config = replace(config, width=width)
        wh = canvas_label_sizes(records, config.img)
        try:
            anchors = torch.from_numpy(fit_anchors(wh, config.num_sizes, config.angles, np.random.default_rng([seed, 1])))
        except ValueError as exc:
            raise UserError(f"{data}: cannot fit anchors to the train labels ({exc}); render more images") from exc
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = RotatedDetector(config, anchors.float()).to(dev)
    params_bn = [p for n, p in model.named_parameters() if p.ndim <= 1]
    params_w = [p for n, p in model.named_parameters() if p.ndim > 1]
    groups = [{"params": params_w, "weight_decay": weight_decay}, {"params": params_bn, "weight_decay": 0.0}]
    if optimizer == "sgd":
        step_rule = torch.optim.SGD(groups, lr=lr, momentum=momentum, nesterov=True)
    else:
        step_rule = torch.optim.AdamW(groups, lr=lr, betas=(momentum, 0.999))
    on_gpu = dev.type == "cuda"
    if workers is None:  # decoding and warping keep a GPU waiting; on the CPU they would only compete
        workers = min(8, os.cpu_count() or 1) if on_gpu else 0
    half = half_precision(dev) if mixed_precision else None
    scaler = torch.amp.GradScaler("cuda", enabled=half == torch.float16)  # bf16 keeps fp32's range: no scaling
    history, epoch, best, spent_s = [], 0, -math.inf, setup_s
    schedule = {"budget_s": None if epochs else budget or DEFAULT_BUDGET_S, "total": None}
    if ckpt is not None:
        model.load_state_dict(ckpt.get("trained", ckpt["model"]))
        step_rule.load_state_dict(ckpt["optimizer"])
        scaler.load_state_dict(ckpt["scaler"])
        history, epoch, best = ckpt["history"], ckpt["epoch"], ckpt["best"]
        kept = ckpt.get("schedule") or {"budget_s": None}
        if not epochs and kept["budget_s"] is not None:  # a budget run keeps its budget and its plan
            if budget is not None and budget != kept["budget_s"]:
                print(f"warning: {last} keeps its budget of {kept['budget_s']:g} s (--budget {budget:g} s ignored); "
                      "pass --epochs to train on for a number of epochs instead", file=sys.stderr)
            schedule, spent_s = kept, kept["spent_s"] + setup_s
        elif not epochs:
            epochs = ckpt["args"]["epochs"]  # an epochs run resumed without --epochs keeps its epochs
            schedule = {"budget_s": None, "total": None}
    averaged = None
    if average:
        averaged = WeightAverage(model, ckpt.get("average_updates", 0) if ckpt else 0)
        if ckpt is not None:
            averaged.model.load_state_dict(ckpt["model"])
    kept_model = model if averaged is None else averaged.model  # what validation scores and checkpoints keep
    trained = ddp.wrap(model, dev)

    canvas = training_canvas(records, config.img) if rect else (config.img, config.img)
    dataset = RboxDataset(records, config.img, Augmentation(mosaic=mosaic) if augment else None, seed, canvas)
    fractions = [s.fraction for s in sources]
    steps_per_epoch = len(ddp.ShardedBatches(list(MixedBatches(sizes, fractions, batch, np.random.default_rng(0))),
                                             rank, world))
    plan = Plan(epochs * steps_per_epoch if epochs else schedule["total"], schedule["budget_s"], spent_s, burn_in,
                started, schedule.get("step_s"), schedule.get("end_s", 0.0), lr_schedule)
    args = {"data": [s.spec() for s in sources], "preset": preset, "epochs": epochs, "budget_s": plan.budget_s,
            "batch": batch, "img": config.img, "seed": seed, "lr": lr, "momentum": momentum,
            "weight_decay": weight_decay, "angle_loss": angle_loss, "burn_in": burn_in, "augment": augment,
            "positive_iou": positive_iou, "optimizer": optimizer, "average": average,
            "neighbour_cells": neighbour_cells, "iou_objectness": iou_objectness, "anchor_fit": anchor_fit,
            "rect": rect, "head_residual": head_residual, "lr_schedule": lr_schedule, "box_loss": box_loss,
            "mosaic": mosaic, "width": width, "canvas": list(canvas), "processes": world,
            "precision": str(half or torch.float32).removeprefix("torch.")}
    summary, state = (history[-1] if history else {}), None
    iteration = summary.get("iterations", 0)
    while plan.go_on(iteration):
        t0 = time.perf_counter()
        dataset.set_epoch(epoch)
        batches = list(MixedBatches(sizes, fractions, batch, np.random.default_rng([seed, epoch])))
        loader = torch.utils.data.DataLoader(dataset, batch_sampler=ddp.ShardedBatches(batches, rank, world),
                                             collate_fn=collate, num_workers=workers, pin_memory=on_gpu)
        trained.train()
        sums: dict[str, float] = {}
        epochs_planned = math.ceil(plan.total / steps_per_epoch) if plan.total else "?"
        bar = progress(loader, total=steps_per_epoch, desc=f"epoch {epoch + 1}/{epochs_planned}", unit="batch")
        steps, tick = 0, time.perf_counter()
        for images, labels in bar:
            if not plan.go_on(iteration):
                break
            rate = plan.rate(iteration, lr)
            for group in step_rule.param_groups:
                group["lr"] = rate
            x = images.to(dev, non_blocking=True).float() / 255
            with torch.autocast(device_type=dev.type, dtype=half or torch.float32, enabled=half is not None):
                raw = trained(x).float()
            loss, terms = detection_loss(raw, labels.to(dev), model.anchors, angle_loss, positive_iou=positive_iou,
                                          cell_margin=config.cell_margin, iou_objectness=iou_objectness,
                                          box_loss=box_loss, anchor_fit=anchor_fit)
            step_rule.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.unscale_(step_rule)
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            scaler.step(step_rule)
            scaler.update()
            if averaged is not None:
                averaged.update(model)
            for k, v in {"loss": float(loss.detach()), **terms}.items():
                sums[k] = sums.get(k, 0.0) + v
            iteration, steps = iteration + 1, steps + 1
            now = time.perf_counter()
            if iteration > 1:  # the process's first step also sets up kernels and caches
                plan.timed(now - tick, iteration, steps_per_epoch)
            tick = now
            bar.set_postfix(loss=f"{sums['loss'] / steps:.3f}", lr=f"{rate:.1e}")
        bar.close()
        if not steps:
            break
        t_end = time.perf_counter()
        row = {"epoch": epoch + 1, "iterations": iteration, "lr": rate, **{k: v / steps for k, v in sums.items()}}
        val = validate(kept_model, val_records, dev, rect) if val_records else None  # each process a share
        if rank == 0:
            row["val_mAP@0.5"] = val["mAP@0.5"] if val else None
            row["val_mAP@0.5:0.95"] = val["mAP@0.5:0.95"] if val else None
        history.append(row)
        epoch += 1
        score = (row.get("val_mAP@0.5") or 0.0) if val_records else -row["loss"]
        if rank == 0:
            plan.replan(iteration, steps_per_epoch)
            plan.late(iteration)  # so that last.pt knows whether the run is done
            row["seconds"] = time.perf_counter() - t0
            state = {"model": kept_model.state_dict(), "config": config.to_json(), "anchors": model.anchors.cpu(),
                     "class_names": list(CLASS_NAMES), "epoch": epoch, "optimizer": step_rule.state_dict(),
                     "scaler": scaler.state_dict(), "history": history, "args": args, "best": max(best, score),
                     "schedule": plan.state(started, spent_s)}
            if averaged is not None:  # the average is the checkpoint's model; resuming needs the trained weights too
                state.update(trained=model.state_dict(), average_updates=averaged.updates)
            if score > best:
                save_checkpoint(out / "best.pt", state)
            save_checkpoint(last, state)
            _write_log(out, history)
        best = max(best, score)
        plan.end_s = time.perf_counter() - t_end
        summary = row
    if state is not None and state["schedule"]["total"] != plan.total:  # the clock ended it before an epoch
        state["schedule"] = plan.state(started, spent_s)  # so that a resumed run knows it is done
        save_checkpoint(last, state)
    ddp.finish()
    return summary
