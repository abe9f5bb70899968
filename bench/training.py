"""Training runs the accuracy benchmarks share: ``synthgen train`` for a wall-clock budget, then
``synthgen eval`` of its best checkpoint on held-out sets, in a child process that can be pinned to one core.

Two runs side by side, each on its own core with one torch thread, see the same machine, so their scores
compare best (``bench.ablation``, ``bench.modes``); a budget run's length in steps depends on that machine.
"""

from __future__ import annotations

import csv
import os
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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
