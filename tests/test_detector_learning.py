"""Detector end to end: the cpu preset overfits 8 rendered images; checkpoints round-trip into
``detect`` and ``eval``; ``--resume`` continues exactly; the CLI's errors are one line, exit 2."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from detector.detect import detect, half_precision, load, load_checkpoint
from synthgen.pictures import SHAPE_COLOURS_BGR
from detector.evaluate import evaluate
from detector.train import train
from synthgen.cli import main
from test_detector import make_toy_dataset

torch.set_num_threads(1)
EVAL_KEYS = {"mAP@0.5", "mAP@0.5:0.95", "per_class", "centre_error_px", "angle_error_deg", "fps"}


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def rendered8(tmp_path_factory) -> Path:
    """8 images rendered by ``synthgen render`` (320x240, close-up) from three demo scans."""
    from synthgen.meshes.demo import DEMO_OBJECTS, scan_like_mesh, write_source
    from synthgen.meshes.library import add

    root = tmp_path_factory.mktemp("rendered8")
    with tempfile.TemporaryDirectory() as tmp:
        for i, obj in enumerate(DEMO_OBJECTS):
            if obj.name in ("soup_can", "tuna_can", "tea_box"):
                folder = Path(tmp) / obj.name
                folder.mkdir()
                mesh = scan_like_mesh(obj, np.random.default_rng([0, i]))
                add(write_source(mesh, folder, obj.name, obj.file_format), name=obj.name, library=root / "meshes")
    result = _cli("backgrounds", "demo", "--out", root / "bg", "--n", 4, "--size", "320x240")
    assert result.exit_code == 0, result.output
    result = _cli("render", "--meshes", root / "meshes", "--backgrounds", root / "bg", "--out", root / "data",
                  "-n", 8, "--seed", 0, "--split", "1:0:0", "--viewpoints", 8, "--width", 320, "--height", 240,
                  "--distance", "0.35:0.5", "--elevation", "60:90", "--objects-per-image", "3:5",
                  "--cache-dir", root / "cache")
    assert result.exit_code == 0, result.output
    return root / "data"


@pytest.fixture(scope="module")
def trained(rendered8, tmp_path_factory) -> Path:
    """The cpu preset trained 60 steps (batch 8 = the whole set) at 160 px on the 160x128 canvas that fits
    the 320x240 images, without augmentation, one anchor per label."""
    out = tmp_path_factory.mktemp("run")
    train(rendered8, preset="cpu", out=out, epochs=60, batch=8, img=160, lr=2e-2, burn_in=10, augment=False,
          positive_iou=None, rect=True)
    return out


def test_cpu_preset_overfits_eight_rendered_images(rendered8, trained, tmp_path):
    labels = json.loads((rendered8 / "annotations" / "instances_train.json").read_text())["annotations"]
    assert len(labels) >= 5  # something to learn
    metrics = evaluate(trained / "last.pt", rendered8, split="train", out=tmp_path / "eval", device="cpu")
    assert metrics["mAP@0.5"] >= 0.9, metrics
    written = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert set(written) == EVAL_KEYS and written["fps"] > 0
    assert cv2.imread(str(tmp_path / "eval" / "pr.png")) is not None
    log = (trained / "log.csv").read_text().splitlines()
    assert len(log) == 61 and log[0].startswith("epoch,iterations,lr,loss")
    assert cv2.imread(str(trained / "curves.png")) is not None


def test_mixed_precision_computes_in_the_devices_half_type_and_learns_as_fp32_does(rendered8, trained, tmp_path):
    """Where the CPU has native bf16 the network runs in it (the run records it, and its losses are not fp32's
    bit for bit); --no-mixed-precision trains in fp32. Both overfit the eight images, with first losses alike."""
    half = half_precision(torch.device("cpu"))
    mixed = load_checkpoint(trained / "last.pt")
    assert mixed["args"]["precision"] == ("bfloat16" if half is torch.bfloat16 else "float32")
    out = tmp_path / "fp32"
    train(rendered8, preset="cpu", out=out, epochs=60, batch=8, img=160, lr=2e-2, burn_in=10, augment=False,
          positive_iou=None, rect=True, mixed_precision=False)
    full = load_checkpoint(out / "last.pt")
    assert full["args"]["precision"] == "float32"
    first = [ckpt["history"][0]["loss"] for ckpt in (mixed, full)]
    assert first[0] == pytest.approx(first[1], rel=0.02)
    if half is not None:
        assert first[0] != first[1], "the mixed run computed in fp32"
    metrics = evaluate(out / "last.pt", rendered8, split="train", out=tmp_path / "eval", device="cpu")
    assert metrics["mAP@0.5"] >= 0.9, metrics


def test_checkpoint_round_trips_into_detect(rendered8, trained, tmp_path):
    ckpt = load_checkpoint(trained / "last.pt")
    assert ckpt["class_names"] == ["ellipse", "rectangle"] and ckpt["config"]["img"] == 160
    assert ckpt["anchors"].shape == (18, 3) and ckpt["epoch"] == 60 and ckpt["args"]["canvas"] == [160, 128]
    assert load(trained / "last.pt", "cpu").rect and not load(trained / "last.pt", "cpu", rect=False).rect
    image = cv2.imread(str(next((rendered8 / "images" / "train").iterdir())))
    first, second = load(trained / "last.pt", "cpu").detect(image), load(trained / "best.pt", "cpu").detect(image)
    assert first and all(d.shape in ("ellipse", "rectangle") and d.rbox.shape == (5,) for d in first)
    assert all(d.rbox[2] >= d.rbox[3] and -90 <= d.rbox[4] < 90 and 0 < d.score <= 1 for d in first)
    assert [d.shape for d in first] == [d.shape for d in second]  # best.pt: the lowest-loss epoch, near the last
    written = detect(rendered8 / "images" / "train", trained / "last.pt", tmp_path / "drawn", device="cpu")
    assert len(written) == 8
    drawn = np.concatenate([cv2.imread(str(p)).reshape(-1, 3) for p in written])
    for colour in SHAPE_COLOURS_BGR.values():
        assert (drawn == colour).all(axis=1).any()


def test_eval_cli_compares_checkpoint_and_classical(rendered8, trained, tmp_path):
    result = _cli("eval", "--weights", trained / "last.pt", "--weights", "classical", "--data", rendered8,
                  "--split", "train", "--out", tmp_path, "--device", "cpu")
    assert result.exit_code == 0, result.output
    rows = result.stdout.strip().splitlines()
    assert rows[0].startswith("detector") and rows[2].startswith("last") and rows[3].startswith("classical")
    for name in ("last", "classical"):
        assert set(json.loads((tmp_path / name / "eval.json").read_text())) == EVAL_KEYS


def test_checkpoint_tracks_a_video_of_the_rendered_images(rendered8, trained, tmp_path):
    from detector.data import load_split
    from detector.detect import Detection
    from detector.evaluate import compute_metrics
    from detector.video import detect_video

    records = load_split(rendered8, "train")
    clip = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (320, 240))
    for rec in records:
        for _ in range(3):  # each rendered image held for three frames
            writer.write(cv2.imread(str(rec.path)))
    writer.release()
    result = detect_video(clip, trained / "last.pt", tmp_path / "out", device="cpu")
    frames = json.loads(result.json.read_text())["frames"]
    assert result.frames == len(frames) == 24
    # Through mp4v and the rectangular letterbox, the frames still score near the images (>= 0.9 on the PNGs
    # through the square letterbox). This toy network (60 steps, no augmentation) has only seen the square
    # canvas's padding: on main's renderer and training schedule the rectangular canvas scores 0.69 on the PNGs
    # themselves, and the same on the video, so the bar is 0.6 -- a net trained with augmentation does not care.
    last_of_each = [[Detection(d["shape"], np.array(d["detected_rbox"]), d["score"]) for d in f["detections"]]
                    for f in frames[2::3]]
    assert compute_metrics(last_of_each, [r.targets for r in records])[0]["mAP@0.5"] >= 0.6
    found = 0
    for k in range(0, 24, 3):  # a still image: every object keeps its id for the three frames
        ids = [sorted(d["id"] for d in f["detections"]) for f in frames[k:k + 3]]
        assert ids[0] == ids[1] == ids[2]
        found += bool(ids[0])
    assert found >= 6  # the toy network may miss everything on a still or two; the ids are checked on the rest


def test_resume_continues_exactly_as_an_uninterrupted_run(tmp_path, monkeypatch):
    import detector.train as train_module

    data = make_toy_dataset(tmp_path / "toy", {"train": 6}, seed=5)
    kw = dict(preset="cpu", epochs=3, batch=4, img=64, lr=5e-3, burn_in=2, device="cpu")
    train(data, out=tmp_path / "straight", **kw)
    write_log = train_module._write_log

    def killed_after_two_epochs(out, history):  # the process dies once epoch 2 is on disk
        write_log(out, history)
        if len(history) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_write_log", killed_after_two_epochs)
    with pytest.raises(KeyboardInterrupt):
        train(data, out=tmp_path / "resumed", **kw)
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "resumed" / "last.pt")["epoch"] == 2
    train(data, out=tmp_path / "resumed", resume=True, **kw)
    a, b = (load_checkpoint(tmp_path / run / "last.pt") for run in ("straight", "resumed"))
    assert a["epoch"] == b["epoch"] == 3
    for weights in ("model", "trained"):  # the average, and the weights it averages
        for k, v in a[weights].items():
            assert torch.equal(v, b[weights][k]), (weights, k)
    assert [h["loss"] for h in a["history"]] == [h["loss"] for h in b["history"]]
    result = _cli("train", "--data", data, "--out", tmp_path / "straight", "--img", 64)
    assert result.exit_code == 2 and "--resume" in result.output  # an existing run is not overwritten
    flipped = "--no-rect" if a["args"]["rect"] else "--rect"
    result = _cli("train", "--data", data, "--out", tmp_path / "straight", "--img", 64, "--resume", flipped)
    assert result.exit_code == 2 and "resume with the same flags" in result.output  # a changed recipe is refused
    other = "step" if a["args"]["lr_schedule"] == "cosine" else "cosine"
    result = _cli("train", "--data", data, "--out", tmp_path / "straight", "--img", 64, "--resume",
                  "--lr-schedule", other)
    assert result.exit_code == 2 and f"--lr-schedule {a['args']['lr_schedule']}" in result.output
    assert ("--rect" if a["args"]["rect"] else "--no-rect") in result.output


def test_train_mixes_datasets_in_every_batch(tmp_path, monkeypatch):
    import detector.data as data_module

    synth = make_toy_dataset(tmp_path / "synth", {"train": 9, "val": 1}, seed=1)
    real = make_toy_dataset(tmp_path / "real", {"train": 2}, seed=2)
    read, seen = data_module.read_image, []
    monkeypatch.setattr(data_module, "read_image", lambda path: seen.append(Path(path)) or read(path))
    result = _cli("train", "--data", synth, "--data", f"{real}:0.25", "--out", tmp_path / "run", "--img", 64,
                  "--epochs", 1, "--batch", 4, "--no-augment", "--head-residual", "neck", "--width", 0.25)
    assert result.exit_code == 0, result.output
    batches = [seen[k:k + 4] for k in range(0, 11, 4)][:3]  # 11 training images: batches of 4, 4, 3 (then val)
    assert [sum(p.is_relative_to(real) for p in b) for b in batches] == [1, 1, 1]  # 0.25 of 4 (and of 3, rounded)
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt["args"]["data"] == [f"{synth}:0.75", f"{real}:0.25"]
    assert not ckpt["config"]["fused_residual"]  # --head-residual neck overrides the cpu preset's fused map
    assert ckpt["config"]["width"] == 0.25 and ckpt["model"]["backbone.stages.0.0.0.weight"].shape[0] == 16
    result = _cli("train", "--data", synth, "--data", f"{real}:0.25", "--out", tmp_path / "run", "--img", 64,
                  "--epochs", 2, "--batch", 4, "--no-augment", "--head-residual", "neck", "--width", 0.25, "--resume")
    assert result.exit_code == 0, result.output  # the same flags resume the run
    assert load_checkpoint(tmp_path / "run" / "last.pt")["epoch"] == 2


@pytest.mark.parametrize("args,needle", [
    (["train", "--data", "{tmp}/nothing", "--out", "{tmp}/run"], "no such dataset folder"),
    (["train", "--data", "{toy}", "--out", "{tmp}/run", "--img", "100"], "multiple of 32"),
    (["train", "--data", "{toy}", "--out", "{tmp}/run", "--angle-loss", "paper"], "add --box-loss terms"),
    (["train", "--data", "{toy}", "--out", "{tmp}/run", "--width", "0"], "channel multiplier"),
    (["eval", "--weights", "{tmp}/missing.pt", "--data", "{toy}", "--split", "train"], "missing.pt"),
    (["eval", "--weights", "{toy}/annotations/instances_train.json", "--data", "{toy}", "--split", "train"],
     "not a detector checkpoint"),
    (["detect", "{tmp}/none.jpg", "--weights", "classical", "--out", "{tmp}/drawn"], "none.jpg"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path, args, needle):
    toy = make_toy_dataset(tmp_path / "toy", {"train": 2})
    result = _cli(*(a.format(tmp=tmp_path, toy=toy) for a in args))
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0]
    assert not (tmp_path / "run").exists() and not (tmp_path / "drawn").exists()


# --- a time budget ---------------------------------------------------------------------------------

def test_durations_parse_and_bad_ones_are_user_errors():
    from detector.train import parse_duration
    from synthgen.errors import UserError

    assert [parse_duration(t) for t in ("90s", "30m", "1.5h", "1h30m", " 2m30s ")] == [90, 1800, 5400, 5400, 150]
    for bad in ("", "10", "5x", "0s", "m"):
        with pytest.raises(UserError, match="--budget"):
            parse_duration(bad)


def test_the_cli_trains_at_the_default_batch_and_its_rate():
    """`synthgen train` with no --batch or --lr gets train()'s batch and the linear rule's rate for it (the CLI
    spells the batch out for its help, so the two must not drift apart)."""
    import inspect

    from detector.cli import train as train_command
    from detector.train import DEFAULT_BATCH, default_lr

    defaults = {p.name: p.default for p in train_command.params}
    assert defaults["batch"] == DEFAULT_BATCH == inspect.signature(train).parameters["batch"].default
    assert defaults["lr"] is None and default_lr(16) == pytest.approx(2e-2) and default_lr(8) == pytest.approx(1e-2)


def test_a_budget_plan_fits_steps_and_epoch_ends_into_the_time_left(monkeypatch):
    import detector.train as train_module

    clock = [0.0]
    monkeypatch.setattr(train_module.time, "perf_counter", lambda: clock[0])
    plan = train_module.Plan(None, budget_s=100.0, spent_s=10.0, burn_in=200, started=0.0)  # 90 s left
    for done in range(1, 11):  # steps of 1 s
        assert plan.total is None and plan.go_on(done - 1)
        clock[0] += 1.0
        plan.timed(1.0, done, steps_per_epoch=10)
    assert plan.total == 10 + 80  # the probe's 10 steps, then 80 s of 1 s steps
    clock[0], plan.end_s = 25.0, 5.0  # the first epoch ended (validation, checkpoints: 5 s)
    plan.replan(10, steps_per_epoch=10)
    assert plan.total == 10 + int((90 - 25 - 5) / (1 + 5 / 10))  # 50: each epoch's end now counts
    lr = 1e-2
    assert plan.rate(32, lr) == lr and plan.rate(33, lr) == lr / 10  # decay at 2/3 of 50
    assert plan.rate(0, lr) == pytest.approx(lr / 7 ** 4)  # burn-in: 15 % of 50 steps, not 200
    clock[0] = 60.0
    plan.replan(40, steps_per_epoch=10)
    assert plan.total == 50  # decayed: no re-plan brings the full rate back
    clock[0] = 84.0
    assert plan.go_on(45)  # 84 + a 1 s step + a 5 s epoch end = 90: just fits
    clock[0] = 84.5
    assert not plan.go_on(46) and plan.total == 46  # out of time: the run ends here
    resumed = train_module.Plan(50, 100.0, spent_s=99.5, burn_in=200, started=84.5, **{
        k: v for k, v in plan.state(started=0.0, spent_s=10.0).items() if k in ("step_s", "end_s")})
    assert not resumed.go_on(46) and resumed.total == 46  # 0.5 s left: no 1 s step and 5 s epoch end


def test_budget_run_stops_on_time_and_a_resumed_one_has_the_time_left(tmp_path, monkeypatch):
    import detector.train as train_module

    data = make_toy_dataset(tmp_path / "toy", {"train": 6, "val": 2}, seed=4)
    budget, kw = 8.0, dict(batch=2, img=64, device="cpu")
    write_log = train_module._write_log

    def killed_after_two_epochs(out, history):
        write_log(out, history)
        if len(history) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_write_log", killed_after_two_epochs)
    with pytest.raises(KeyboardInterrupt):
        train(data, out=tmp_path / "run", budget=budget, **kw)
    monkeypatch.undo()
    spent = load_checkpoint(tmp_path / "run" / "last.pt")["schedule"]["spent_s"]
    assert 0 < spent < budget
    train(data, out=tmp_path / "run", resume=True, **kw)  # no --budget: the run's own
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    schedule, history = ckpt["schedule"], ckpt["history"]
    assert schedule["budget_s"] == budget and history[-1]["iterations"] == schedule["total"] > 6
    assert spent < schedule["spent_s"] <= budget + 1.0  # on time (1 s for a slow last step on a shared machine)
    # the decay fitted into the budget; the default rate is 1.25e-3 per image of the batch of 2
    assert history[-1]["lr"] == pytest.approx(2.5e-4)
    assert (tmp_path / "run" / "best.pt").is_file()
    train(data, out=tmp_path / "run", resume=True, **kw)  # a finished budget run takes no further step
    assert load_checkpoint(tmp_path / "run" / "last.pt")["history"] == history


def test_a_budget_plan_follows_the_pace_when_the_first_steps_were_slow():
    """Ten probe steps at 5 s (the machine busy), then 0.5 s steps: the plan grows with the pace instead of
    decaying the rate on the probe's estimate (30 steps in 100 s)."""
    import time

    from detector.train import Plan

    plan = Plan(None, budget_s=100.0, spent_s=0.0, burn_in=0, started=time.perf_counter())
    for done in range(1, 11):
        plan.timed(5.0, done, steps_per_epoch=1000)
    assert 25 <= plan.total <= 30
    for done in range(11, 71):
        plan.timed(0.5, done, steps_per_epoch=1000)
    assert plan.total > 200 and plan.rate(70, 1e-2) == 1e-2  # not decayed at 70 steps of ~230
    assert plan.rate(plan.total - 1, 1e-2) == pytest.approx(1e-3)


def test_train_starts_its_own_processes_as_torchrun_would(tmp_path):
    """``synthgen train --processes 2`` trains exactly as ``torchrun --nproc_per_node 2`` does: the same
    weights, steps and checkpoint."""
    import os
    import subprocess
    import sys

    data = make_toy_dataset(tmp_path / "toy", {"train": 9, "val": 2}, seed=6)
    env = {**os.environ, "SYNTHGEN_QUIET": "1", "OMP_NUM_THREADS": "1"}
    flags = ["train", "--data", str(data), "--img", "64", "--batch", "4", "--epochs", "2", "--device", "cpu"]
    launchers = {"torchrun": [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                              "-m", "synthgen", *flags],
                 "own": [sys.executable, "-m", "synthgen", *flags, "--processes", "2"]}
    for name, command in launchers.items():
        result = subprocess.run([*command, "--out", str(tmp_path / name)], env=env, capture_output=True, text=True,
                                timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
    a, b = (load_checkpoint(tmp_path / name / "last.pt") for name in launchers)
    assert a["args"]["processes"] == b["args"]["processes"] == 2
    # 9 images in global batches of 4, 4 and 1; the last, smaller than the 2 processes, is skipped
    assert [h["iterations"] for h in a["history"]] == [h["iterations"] for h in b["history"]] == [2, 4]
    for k, v in a["trained"].items():
        assert torch.equal(v, b["trained"][k]), k
    detector = load(tmp_path / "own" / "best.pt", device="cpu")
    assert isinstance(detector.detect(np.zeros((96, 128, 3), np.uint8), conf=0.0), list)


def _validate_in_two_processes(weights: Path, data: Path):
    """Process r of :func:`detector.ddp.launch`: validation of ``weights`` on ``data``'s train split in a group."""
    from detector import ddp
    from detector.data import load_split
    from detector.train import validate

    ddp.start(torch.device("cpu"))
    model = load(weights, device="cpu").model
    if ddp.world()[0]:  # process 0's weights must be what every share is scored with
        torch.nn.init.zeros_(next(model.parameters()))
    try:
        return validate(model, load_split(data, "train"), torch.device("cpu"), rect=True)
    finally:
        ddp.finish()


def test_validation_shared_by_two_processes_scores_as_one_does(rendered8, trained):
    from detector import ddp
    from detector.data import load_split
    from detector.train import validate

    alone = validate(load(trained / "last.pt", device="cpu").model, load_split(rendered8, "train"),
                     torch.device("cpu"), rect=True)
    assert alone["mAP@0.5"] > 0.3  # the overfitted model finds its tops: a score worth comparing
    shared = ddp.launch(2, _validate_in_two_processes, weights=trained / "last.pt", data=rendered8)
    assert shared == alone


def test_train_processes_follow_the_cores_and_the_batch(monkeypatch):
    from detector.ddp import processes_for
    from synthgen.errors import UserError

    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    assert [processes_for(cpu, batch, None) for batch in (2, 4, 8, 16)] == [1, 1, 2, 2]
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(16)))
    assert processes_for(cpu, 8, None) == 2 and processes_for(cpu, 64, None) == 16
    assert processes_for(cpu, 8, 3) == 3 and processes_for(gpu, 64, None) == 1
    for device, asked, words in ((cpu, 0, "1 or more"), (gpu, 2, "torchrun")):
        with pytest.raises(UserError, match=words):
            processes_for(device, 8, asked)
    monkeypatch.setenv("WORLD_SIZE", "2")  # inside torchrun's processes: none of its own
    assert processes_for(cpu, 8, None) == 1


def test_train_bad_processes_is_one_line_exit_2_with_nothing_written(tmp_path):
    toy = make_toy_dataset(tmp_path / "toy", {"train": 2})
    result = _cli("train", "--data", toy, "--out", tmp_path / "run", "--processes", 3, "--batch", 2, "--img", 64)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "smaller than the 3 training processes" in lines[0]
    assert not (tmp_path / "run").exists()


def test_onnx_export_detects_as_torch_does_and_detect_runs_it(rendered8, trained, tmp_path):
    pytest.importorskip("onnxruntime", reason="the onnx extra is not installed (pip install -e '.[onnx]')")
    import shutil

    from detector.onnx_model import OnnxNetwork

    weights = tmp_path / "last.pt"
    shutil.copy(trained / "last.pt", weights)
    result = _cli("export-model", weights, "--onnx")
    assert result.exit_code == 0, result.output
    torch_det, onnx_det = load(weights, device="cpu", onnx=False), load(weights, device="cpu")
    assert isinstance(onnx_det.model, OnnxNetwork) and not isinstance(torch_det.model, OnnxNetwork)
    x = torch.rand(1, 3, 160, 160)
    with torch.inference_mode():
        np.testing.assert_allclose(onnx_det.model(x).numpy(), torch_det.model(x).numpy(), atol=1e-4)
    checked = 0
    for path in sorted((rendered8 / "images" / "train").iterdir()):
        image = cv2.imread(str(path))
        a, b = torch_det.detect(image, conf=0.05), onnx_det.detect(image, conf=0.05)
        assert [d.shape for d in a] == [d.shape for d in b]
        for d, e in zip(a, b):
            np.testing.assert_allclose(e.rbox, d.rbox, atol=1e-2)
            assert abs(e.score - d.score) < 1e-4
            checked += 1
    assert checked > 5
    # the export takes any canvas: video's rectangular letterbox runs it too, as torch does
    torch_rect, onnx_rect = load(weights, device="cpu", onnx=False, rect=True), load(weights, device="cpu", rect=True)
    assert isinstance(onnx_rect.model, OnnxNetwork)
    x = torch.rand(1, 3, 96, 160)
    with torch.inference_mode():
        np.testing.assert_allclose(onnx_rect.model(x).numpy(), torch_rect.model(x).numpy(), atol=1e-4)
    # a checkpoint trained on after the export: torch again, with a warning naming the stale export
    ckpt = torch.load(weights, weights_only=True)
    ckpt["epoch"] += 1
    torch.save(ckpt, weights)
    result = _cli("detect", rendered8 / "images" / "train", "--weights", weights, "--out", tmp_path / "drawn")
    assert result.exit_code == 0 and "warning: " in result.output and "export-model" in result.output
    assert not isinstance(load(weights, device="cpu").model, OnnxNetwork)
