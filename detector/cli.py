"""``synthgen train``, ``eval``, ``detect`` and ``export-model``: thin click layers over
:func:`detector.train.train`, :func:`detector.evaluate.evaluate`, :func:`detector.detect.detect` and
:func:`detector.onnx_model.export_onnx`."""

from __future__ import annotations

from pathlib import Path

import click

from synthgen.options import SEED


@click.command("train")
@click.option("--data", required=True, multiple=True,
              help="Dataset folder (COCO-rotated), or FOLDER:FRACTION to draw that share of every batch from it; "
                   "repeat to mix (--data SYNTH --data REAL:0.3).")
@click.option("--preset", type=click.Choice(["cpu", "paper"]), default="cpu", show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=Path("runs/train"), show_default=True)
@click.option("--budget", default=None, metavar="DURATION",
              help="Wall-clock time the run may take, such as 30m, 90s or 1h30m: the schedule, warm-up and decay "
                   "are fitted to it and the run stops on time with its checkpoints (default: 40m; a resumed run "
                   "keeps its own budget's remaining time).")
@click.option("--epochs", type=int, default=None, help="Train this many epochs instead of a budget (wins when given).")
@click.option("--batch", type=int, default=16, show_default=True,
              help="Images a step, shared by the processes. 16 (at twice the rate) against 8 in 40 minutes: "
                   "held-out mAP@0.5 0.795-0.838 against 0.768-0.823 on ten sets of make train's path, and above "
                   "on all eight of the user path's (bench/ABLATION.md).")
@click.option("--img", type=int, default=None,
              help="Input size (multiple of 32); default: the preset's (cpu 256, paper 416). For the cpu preset "
                   "320 and 416 lost in 20 minutes, and 192 in 40 (held-out scene mAP@0.5 0.203 against "
                   "0.212-0.263); under today's recipe 320 lost in 40 (0.613-0.640 against 0.643-0.671 on four "
                   "sets of the demo objects; bench/ABLATION.md).")
@click.option("--device", default="auto", show_default=True, help="auto | cpu | cuda[:N]")
@click.option("--lr", type=float, default=None,
              help="The starting rate (after the burn-in); default: 1.25e-3 per image of --batch (2e-2 at 16, 1e-2 "
                   "at 8). At batch 8, 2e-2 trailed 1e-2 on both paths: validation mAP@0.5 0.416 against 0.542 at "
                   "1,800 steps on make train's (bench/ABLATION.md).")
@click.option("--lr-schedule", type=click.Choice(["step", "cosine"]), default="step", show_default=True,
              help="step: --lr for 2/3 of the iterations, then /10 (the paper's); cosine: down to --lr/100. Cosine "
                   "lost: validation mAP@0.5 0.368 against 0.503 after 6,600 steps of 40 minutes (bench/ABLATION.md).")
@click.option("--optimizer", type=click.Choice(["sgd", "adamw"]), default="sgd", show_default=True,
              help="adamw was measured with --lr 1e-3 (the default --lr is SGD's) and lost: bench/ABLATION.md.")
@click.option("--ema/--no-ema", "average", default=True, show_default=True,
              help="Validate and keep the running average of the weights rather than the latest ones.")
@click.option("--angle-loss", type=click.Choice(["paper", "periodic"]), default="periodic", show_default=True,
              help="The angle term of --box-loss terms; ProbIoU has no separate angle term "
                   "(paper needs --box-loss terms).")
@click.option("--positive-iou", type=float, default=0.35, show_default=True,
              help="Also make every anchor of a label's cell with centred IoU >= this responsible "
                   "(above 1: only the paper's single best anchor). 0.35 gives a label about 7 anchors, 0.5 "
                   "about 4; in 40 minutes 0.35 scored mAP@0.5 0.631-0.661 against 0.569-0.582 on a held-out "
                   "set that had no part in the choice, two seeds; under --anchor-fit 0.25 lost on make train's path "
                   "(0.609-0.636 against 0.643-0.671, four sets) and tied on the user path (bench/ABLATION.md).")
@click.option("--box-loss", type=click.Choice(["terms", "probiou"]), default="probiou", show_default=True,
              help="probiou: 1 - ProbIoU of the decoded box and its label (the boxes' Gaussians), as YOLOv8-OBB "
                   "trains; terms: the paper's centre, size and angle terms. In 40 minutes (seed 0) probiou led: held-out "
                   "mAP@0.5 0.451 against 0.444 over five sets, mAP@0.5:0.95 0.193 against 0.177, inside the spread "
                   "of three seeds of the default (0.418-0.451; bench/ABLATION.md).")
@click.option("--neighbour-cells/--no-neighbour-cells", default=False, show_default=True,
              help="Let the two cells beside a label's centre cell predict it too (YOLOv5's cell margin of 0.5); "
                   "lost in one 20-minute budget: held-out mAP@0.5 0.156 against 0.212 (bench/ABLATION.md).")
@click.option("--iou-objectness/--no-iou-objectness", default=False, show_default=True,
              help="Train a responsible predictor's confidence towards its box's IoU with the label, not 1; lost in "
                   "one 20-minute budget: held-out mAP@0.5 0.160 against 0.212 (bench/ABLATION.md).")
@click.option("--anchor-fit/--no-anchor-fit", default=True, show_default=True,
              help="Train each responsible predictor's confidence towards its anchor's centred IoU with the label over "
                   "that of the label's best anchor (1 for the best; less for the others --positive-iou adds), not 1 "
                   "for all. In 40 minutes: held-out mAP@0.5 0.674-0.701 against 0.621-0.654 on six sets of the demo "
                   "objects (seed 0); on the user path's scans a tie at seed 0 (0.378-0.490 against 0.388-0.489, three "
                   "sets) and a lead at seed 1 (0.363-0.525 against 0.277-0.430, five) (bench/ABLATION.md).")
@click.option("--head-residual", type=click.Choice(["fused", "neck"]), default=None,
              help="The head's residual block on the fused map (the paper's) or at the neck width; default: the "
                   "preset's (both: fused). At the neck width a cpu step is a fifth cheaper but learns less: "
                   "held-out mAP@0.5 0.419 against 0.437 in 40 minutes (bench/ABLATION.md).")
@click.option("--width", type=float, default=None,
              help="The backbone's channel multiplier (Darknet-53's channels times this, in multiples of 8); "
                   "default: the preset's (cpu 0.125, paper 1). 0.25 lost in 40 minutes: held-out mAP@0.5 0.313 "
                   "against 0.343-0.379 for two seeds of the default (bench/ABLATION.md).")
@click.option("--rect/--no-rect", default=True, show_default=True,
              help="Train on the rectangle of multiples of 32 that holds the letterboxed images (when they all "
                   "have one shape) instead of the --img square: the same scale, fewer pixels.")
@click.option("--mosaic", type=float, default=0.0, show_default=True,
              help="The chance that a training item is a mosaic of four images, one per quadrant about a random "
                   "point (YOLOv4's; labels the quadrants cut are ignored). 0.5 lost in 40 minutes: held-out mAP@0.5 "
                   "0.361 against 0.418-0.451 for three seeds of the default (bench/ABLATION.md).")
@click.option("--mixed-precision/--no-mixed-precision", default=True, show_default=True,
              help="Run the network in half precision where the device computes it natively: fp16 on CUDA, bf16 on "
                   "a CPU with AVX512-BF16 or AMX (fp32 elsewhere); weights, loss and optimiser stay fp32. On this "
                   "machine's cores bf16 took 26-34 % more steps in 40 minutes and led fp32 on both held-out sets at "
                   "two seeds: mAP@0.5 0.594-0.708 against 0.580-0.675 (bench/ABLATION.md).")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--workers", type=int, default=None, help="Data-loading processes (default: 0 on CPU, 8 with CUDA).")
@click.option("--processes", type=int, default=None,
              help="Training processes on the CPU, sharing each batch (DDP) and the cores (default: one per core, "
                   "at most one per 4 images of --batch; 1: one process with every core's threads). On 2 cores two "
                   "processes beat one in 40 minutes: held-out mAP@0.5 0.387 against 0.362 with 18 % more steps "
                   "(bench/ABLATION.md).")
@click.option("--no-augment", is_flag=True, help="Train on the letterboxed images as they are.")
@click.option("--fresh-images", default="auto", show_default=True, metavar="auto|N",
              help="Top up the train split of a dataset 'synthgen render' made (one --data) to N images before "
                   "training: more of its own command's train images (its objects' train renders on its train "
                   "backgrounds, new layouts and camera effects; val and test untouched), rendered into OUT/fresh "
                   "within the budget. auto: 285 per budget minute (11,400 in 40 minutes) for a paste-mode dataset "
                   "(none for --epochs, scene mode or several --data); 0: off. On the user path's 3,000 images auto "
                   "(9,000 more, 1.5 minutes) led on all six held-out sets: mAP@0.5 0.663-0.761 against 0.599-0.729 "
                   "(bench/MODES.md).")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last.pt (fresh if none).")
def train(data, preset, out, budget, epochs, batch, img, device, lr, lr_schedule, optimizer, average, angle_loss,
          positive_iou, box_loss, neighbour_cells, iou_objectness, anchor_fit, head_residual, width, rect, mosaic,
          mixed_precision, seed, workers, processes, no_augment, fresh_images, resume):
    """Train the rotated ellipse/rectangle detector on DATA's train split (on a multi-core CPU, or under torchrun:
    in several processes)."""
    from detector import ddp
    from detector.detect import resolve_device
    from detector.fresh import top_up
    from detector.train import DEFAULT_BUDGET_S, check_flags, check_run_folder, parse_duration, train as train_fn

    processes = ddp.processes_for(resolve_device(device), batch, processes)
    budget = None if budget is None else parse_duration(budget)
    check_flags(preset=preset, img=img, epochs=epochs, budget=budget, batch=batch, lr=lr, optimizer=optimizer,
                angle_loss=angle_loss, positive_iou=positive_iou, head_residual=head_residual, box_loss=box_loss,
                lr_schedule=lr_schedule, mosaic=mosaic, width=width, workers=workers)
    check_run_folder(out, resume)  # so that bad input renders no fresh images
    data, setup_s = top_up(list(data), out, fresh_images, None if epochs else budget or DEFAULT_BUDGET_S)
    summary = ddp.launch(processes, train_fn, data=data, preset=preset, out=out, epochs=epochs,
                         budget=budget, setup_s=setup_s, batch=batch, img=img,
                         device=device, resume=resume, seed=seed, lr=lr, angle_loss=angle_loss, workers=workers,
                         augment=not no_augment, positive_iou=positive_iou, optimizer=optimizer, average=average,
                         neighbour_cells=neighbour_cells, iou_objectness=iou_objectness, anchor_fit=anchor_fit,
                         rect=rect, head_residual=head_residual, lr_schedule=lr_schedule, box_loss=box_loss,
                         mosaic=mosaic, width=width, mixed_precision=mixed_precision)
    val = summary.get("val_mAP@0.5")
    click.echo(f"epoch {summary.get('epoch')}: loss {summary.get('loss', float('nan')):.4f}"
               + (f", val mAP@0.5 {val:.3f}" if val is not None else "") + f"; checkpoints in {out}/")


@click.command("eval")
@click.option("--weights", "weights", required=True, multiple=True,
              help="Checkpoint (.pt), 'classical', or ultralytics:PATH.onnx for an Ultralytics OBB model exported "
                   "by bench/peer_export.py; repeat to compare detectors side by side.")
@click.option("--data", required=True, type=click.Path(path_type=Path))
@click.option("--split", type=click.Choice(["train", "val", "test"]), default="test", show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=Path("runs/eval"), show_default=True,
              help="eval.json and pr.png go here (with several --weights: into OUT/<name>/).")
@click.option("--device", default="auto", show_default=True)
def eval_(weights, data, split, out, device):
    """mAP@0.5, mAP@0.5:0.95, per-class AP, centre/angle errors and FPS on DATA's split."""
    from detector.evaluate import evaluate, format_table

    results = {}
    for w in weights:
        name = "classical" if w == "classical" else Path(w).stem
        label = name if name not in results else f"{name}{len(results)}"
        results[label] = evaluate(w, data, split, out if len(weights) == 1 else out / label, device)
    click.echo(format_table(results))


@click.command("detect")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--weights", required=True, help="Checkpoint (.pt), 'classical' or ultralytics:PATH.onnx (see eval).")
@click.option("--out", type=click.Path(path_type=Path), default=Path("runs/detect"), show_default=True)
@click.option("--conf", type=float, default=0.25, show_default=True)
@click.option("--device", default="auto", show_default=True)
@click.option("--max-frames", type=int, default=None, help="Video or camera: stop after this many frames.")
def detect(source, weights, out, conf, device, max_frames):
    """Draw detections on an image, a folder of images, a video file or a camera (SOURCE = its index, e.g. 0).

    A video or camera is tracked (an id per object, its rbox the median of its last 10 detections) and
    written as OUT/NAME.mp4 with the drawings and OUT/NAME.json with the detections per frame.
    """
    from detector.video import detect_video, is_video_source

    if is_video_source(source):
        r = detect_video(source, weights, out, conf, device, max_frames)
        dropped = f", {r.dropped} camera frames dropped" if r.dropped else ""
        click.echo(f"{r.frames} frames at {r.fps:.1f} FPS, {r.tracks} tracks{dropped}: {r.mp4}, {r.json}")
        return
    from detector.detect import detect as detect_fn

    written = detect_fn(source, weights, out, conf, device)
    click.echo(f"{len(written)} image(s) drawn into {out}/")


@click.command("export-model")
@click.argument("weights", type=click.Path(path_type=Path))
@click.option("--onnx", "as_onnx", is_flag=True, help="As ONNX, beside WEIGHTS (its name with .onnx).")
def export_model(weights, as_onnx):
    """Write a checkpoint's network in another format; `detect` and `eval` run WEIGHTS.onnx on the CPU."""
    from detector.onnx_model import export_onnx
    from synthgen.errors import UserError

    if not as_onnx:
        raise UserError("export-model: name the format, --onnx (the only one so far)")
    click.echo(f"wrote {export_onnx(weights)}")
