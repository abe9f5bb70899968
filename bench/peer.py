"""``make bench-peer``: synthgen's cpu preset against Ultralytics YOLOv8n-OBB trained from scratch on the
same data for the same wall-clock budget on this machine, both scored by synthgen's rotated mAP on the
same held-out split; writes ``runs/bench/peer.json`` and keeps the peer's weights in ``runs/bench/peer/``.

``python -m bench.peer --data DS --budget 40m --peer-python .peer-venv/bin/python [--heldout H]``:

1. ``synthgen export DS --format yolo-obb`` (what the peer reads: the same train and val images);
2. the peer trains in its own virtual environment (:mod:`bench.peer_train`), with the threads
   Ultralytics picks on the CPU and no data workers, offline, with its settings in runs/bench/peer-config,
   and Ultralytics' own exporter writes its ``best.onnx`` there too (``bench/peer_export.py``);
3. synthgen trains in one process (``--processes 1``) with the same threads (``OMP_NUM_THREADS``) and no
   data workers (its CPU default) for the same budget, with its default recipe on the same images
   (``--fresh-images 0``: a small dataset's top-up would give it images the peer never sees), and
   ``synthgen export-model`` writes its ``best.onnx``;
4. ``synthgen eval`` (this environment's) scores each on the held-out split ``H`` (``--split``, default test;
   default ``H``: the split ``bench_detector`` renders with another seed and other backgrounds into
   runs/bench/heldout) -- the peer through ``--weights ultralytics:PATH.onnx`` (:mod:`detector.ultralytics_peer`:
   Ultralytics' letterbox, decoding and NMS around its network) -- both networks on onnxruntime on the CPU
   with the same threads, so that their ``fps`` compare.

Each stage's command is printed. ``setup.trained_s`` in peer.json records the seconds each training
took by its own clock: Ultralytics checks its ``time`` budget only now and then (a 1-minute smoke run
took 81 s), synthgen's stops within its budget. ``setup.threads`` holds the torch threads each detector
trained with (the peer's as it reported them, synthgen's as its torch starts under the same environment),
and ``setup.load_average`` the machine's 1-, 5- and 15-minute load averages as each training ended: the
two cores are shared, and both figures say how much of them each run had. Re-running starts both
trainings afresh.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from bench.training import eval_scores

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "runs" / "bench"
FIND_PEER_PACKAGES = ("import importlib.util as u, sys; "
                      "sys.exit(any(not u.find_spec(m) for m in ('ultralytics', 'onnx')))")
KEYS = ("mAP@0.5", "mAP@0.5:0.95", "AP50_ellipse", "AP50_rectangle", "fps")


def _run(command: list, env: dict | None = None) -> None:
    print("+ " + " ".join(str(c) for c in command), file=sys.stderr, flush=True)
    subprocess.run([str(c) for c in command], check=True, cwd=ROOT, env={**os.environ, **(env or {})})


def _torch_threads(env: dict) -> int:
    """The threads this environment's torch starts with under ``env`` (what ``synthgen train`` uses)."""
    command = [sys.executable, "-c", "import torch; print(torch.get_num_threads())"]
    return int(subprocess.run(command, check=True, capture_output=True, text=True, env={**os.environ, **env}).stdout)


def _scores(eval_json: Path) -> dict:
    """The five figures peer.json keeps, from an ``eval.json``."""
    return {**eval_scores(eval_json.parent), "fps": json.loads(eval_json.read_text())["fps"]}


def main(argv: list[str] | None = None) -> dict:
    from detector.train import DEFAULT_BATCH, parse_duration
    from detector.data import load_split
    from detector.model import PRESETS
    from synthgen.atomic import write_json
    from synthgen.errors import UserError

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT / "datasets" / "train")
    parser.add_argument("--budget", default="40m")
    parser.add_argument("--peer-python", type=Path, default=ROOT / ".peer-venv" / "bin" / "python")
    parser.add_argument("--heldout", type=Path, default=None)
    parser.add_argument("--split", choices=("train", "val", "test"), default="test", help="the held-out split")
    parser.add_argument("--img", type=int, default=PRESETS["cpu"].img, help="both detectors' input size")
    parser.add_argument("--batch", type=int, default=DEFAULT_BATCH,
                        help="both detectors' batch: synthgen's default, which is Ultralytics' default too")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    budget_s = parse_duration(args.budget)
    data, out = args.data.resolve(), args.out.resolve()
    try:  # before half an hour of training, not after
        if not args.peer_python.is_file():
            raise UserError(f"--peer-python {args.peer_python}: no such file: make the peer's environment with "
                            "`make .peer-venv/.installed`, or pass its python")
        if subprocess.run([args.peer_python, "-c", FIND_PEER_PACKAGES]).returncode:
            raise UserError(f"--peer-python {args.peer_python} lacks ultralytics or onnx (its exporter's): re-run "
                            "`make .peer-venv/.installed`, or pip install them there")
        if args.heldout is None:
            from bench.bench_detector import _heldout

            heldout = _heldout()
            if heldout is None:
                raise UserError("meshes/ is empty, so the held-out split cannot be rendered: run `make dataset` first")
        else:
            heldout = args.heldout.resolve()
        if not load_split(heldout, args.split):
            raise UserError(f"--heldout {heldout}: its {args.split} split holds no images: pass --split")
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(UserError.exit_code)
    synthgen = [sys.executable, "-m", "synthgen"]
    peer_dir, ours_dir = out / "peer", out / "synthgen"
    for folder in (peer_dir, ours_dir, out / "eval-peer", out / "eval-synthgen"):
        shutil.rmtree(folder, ignore_errors=True)
    quiet = {"SYNTHGEN_QUIET": "1"}

    _run(synthgen + ["export", data, "--format", "yolo-obb"])
    offline = {"YOLO_OFFLINE": "1", "YOLO_CONFIG_DIR": str(out / "peer-config")}
    _run([args.peer_python, ROOT / "bench" / "peer_train.py", data / "yolo-obb.yaml", peer_dir, budget_s, args.img,
          args.batch], env=offline)
    load = {"yolov8n-obb": os.getloadavg()}
    threads = int((peer_dir / "threads.txt").read_text())
    _run([args.peer_python, ROOT / "bench" / "peer_export.py", peer_dir / "weights" / "best.pt"], env=offline)
    same_threads = {**quiet, "OMP_NUM_THREADS": str(threads)}
    _run(synthgen + ["train", "--data", data, "--out", ours_dir, "--budget", f"{budget_s:g}s", "--img", args.img,
                     "--batch", args.batch, "--device", "cpu", "--workers", 0, "--processes", 1, "--fresh-images", 0],
         env=same_threads)
    load["synthgen"] = os.getloadavg()
    _run(synthgen + ["export-model", ours_dir / "best.pt", "--onnx"], env=quiet)
    _run(synthgen + ["eval", "--weights", ours_dir / "best.pt", "--data", heldout, "--split", args.split,
                     "--out", out / "eval-synthgen", "--device", "cpu"], env=same_threads)
    _run(synthgen + ["eval", "--weights", f"ultralytics:{peer_dir / 'weights' / 'best.onnx'}", "--data", heldout,
                     "--split", args.split, "--out", out / "eval-peer", "--device", "cpu"], env=same_threads)
    import torch

    peer_rows = list(csv.DictReader((peer_dir / "results.csv").open()))
    trained_s = {"synthgen": torch.load(ours_dir / "last.pt", weights_only=True)["schedule"]["spent_s"],
                 "yolov8n-obb": float(peer_rows[-1]["time"]) if peer_rows else None}  # each one's own clock
    result = {"budget_s": budget_s, "synthgen": _scores(out / "eval-synthgen" / "eval.json"),
              "yolov8n-obb": _scores(out / "eval-peer" / "eval.json"),
              "setup": {"threads": {"synthgen": _torch_threads(same_threads), "yolov8n-obb": threads}, "workers": 0,
                        "img": args.img, "batch": args.batch, "data": str(data),
                        "heldout": str(heldout), "split": args.split, "device": "cpu", "runtime": "onnxruntime",
                        "machine_cpus": os.cpu_count(),
                        "peer_weights": str(peer_dir / "weights"), "trained_s": trained_s,
                        "load_average": {name: [round(x, 2) for x in avg] for name, avg in load.items()}}}
    write_json(out / "peer.json", result)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
