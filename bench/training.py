"""Training runs the accuracy benchmarks share: ``synthgen train`` for a wall-clock budget, then
``synthgen eval`` of its best checkpoint on held-out sets, in a child process that can be pinned to one core.

Two runs side by side, each on its own core with one torch thread, see the same machine, so their scores
compare best (``bench.ablation``, ``bench.modes``); a budget run's length in steps depends on that machine.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def synthgen(*args: str, refused_ok: bool = False) -> bool:
    """Run one ``synthgen`` command (quiet); False where it refused its input (exit 2) and ``refused_ok``."""
    done = subprocess.run([sys.executable, "-m", "synthgen", *args], cwd=ROOT,
                          env={**os.environ, "SYNTHGEN_QUIET": "1"})
    if done.returncode == 2 and refused_ok:
        return False
    if done.returncode != 0:
        sys.exit(f"error: `synthgen {' '.join(args)}` failed (exit {done.returncode}); fix it and re-run to resume")
    return True


def eval_scores(eval_dir: Path) -> dict:
    """The four figures the accuracy tables keep, from ``synthgen eval``'s ``eval.json`` in ``eval_dir``."""
    m = json.loads((eval_dir / "eval.json").read_text())
    per = m["per_class"]
    return {"mAP@0.5": m["mAP@0.5"], "mAP@0.5:0.95": m["mAP@0.5:0.95"],
            "AP50_ellipse": per["ellipse"]["AP@0.5"], "AP50_rectangle": per["rectangle"]["AP@0.5"]}


def figure(value: float | None) -> str:
    """A score as the tables print it; "-" where the set holds no label of that class."""
    return "-" if value is None else f"{value:.3f}"


def train_then_score(run: Path, data: Path, flags: list[str], budget: str, scores: list[tuple[Path, str, Path]],
                     core: int | None) -> subprocess.Popen:
    """Start training into ``run`` (resumed if there) on ``data`` with ``flags``, then score ``run/best.pt`` on
    each ``(set, split, out)`` of ``scores``; pinned to ``core`` with one thread when it is given."""
    synthgen = f"{shlex.quote(sys.executable)} -m synthgen"
    steps = [f"{synthgen} train --data {data} --out {run} --budget {budget} --device cpu --resume {shlex.join(flags)}"]
    steps += [f"{synthgen} eval --weights {run}/best.pt --data {held_out} --split {split} --out {out} --device cpu"
              for held_out, split, out in scores]
    script = " && ".join(steps)
    env = {**os.environ, "SYNTHGEN_QUIET": "1"}
    if core is not None:
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    print(f"+ {script}", file=sys.stderr, flush=True)
    pin = (lambda: os.sched_setaffinity(0, {core})) if core is not None else None
    return subprocess.Popen(["bash", "-c", script], cwd=ROOT, env=env, preexec_fn=pin)


def steps_trained(run: Path) -> int:
    """The optimiser steps a finished run took (the last row of its log)."""
    return int(list(csv.DictReader((run / "log.csv").open()))[-1]["iterations"])
