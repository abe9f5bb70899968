"""Held-out sets for checkpoints, as issue 12 judges ``make train``'s: each a 300-image test split rendered with a
seed of its own on 16 procedural table tops of that seed (``backgrounds demo --seed S``), which no training image
used, every other render option at its default; each checkpoint scored on each set by ``synthgen eval``. Writes
``OUT/heldout.json`` and prints the table (mAP@0.5, mAP@0.5:0.95 in brackets, AP50 ellipse / rectangle, and the
mean over the sets).

``python -m bench.heldout --weights RUN/best.pt [ultralytics:PEER.onnx ...] --seeds 3838,3939 [--names a,b]
[--meshes meshes] [-n 300] [--render-flags "--camera custom --width 640 --height 480 --fx 1067"]
[--out runs/bench/heldout-sets]``: ``--weights`` takes what ``synthgen eval --weights`` takes; a checkpoint is
named by its run folder unless ``--names`` names them.

A set measures a choice honestly once: after choosing on it, render new seeds. Every set and every score is
kept, so re-running resumes, and another checkpoint is scored on the same sets.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from bench.training import ROOT, eval_scores, figure, synthgen

OUT = ROOT / "runs" / "bench" / "heldout-sets"
BACKGROUNDS = 16


def heldout_set(out: Path, meshes: Path, seed: int, n: int, render_flags: list[str]) -> Path:
    """Render (or resume) the held-out set of ``seed`` under ``out``: its own table tops, a test split only."""
    backgrounds = out / f"backgrounds-{seed}"
    synthgen("backgrounds", "demo", "--out", str(backgrounds), "--n", str(BACKGROUNDS), "--seed", str(seed),
             "--if-empty")
    data = out / f"set-{seed}"
    synthgen("render", "--meshes", str(meshes), "--backgrounds", str(backgrounds), "--out", str(data), "-n", str(n),
             "--seed", str(seed), "--split", "0:0:1", "--workers", "2", *render_flags)
    return data


def score(weights: str, data: Path, out: Path) -> dict:
    """``synthgen eval`` of ``weights`` on ``data``'s test split into ``out`` (kept: a second call reads it)."""
    if not (out / "eval.json").is_file():
        synthgen("eval", "--weights", weights, "--data", str(data), "--split", "test", "--out", str(out),
                 "--device", "cpu")
    return eval_scores(out)


def _weights(spec: str) -> tuple[str, Path]:
    """``(prefix, path)`` of a ``--weights`` value: ``ultralytics:`` or nothing, and the file, resolved."""
    prefix = "ultralytics:" if spec.startswith("ultralytics:") else ""
    return prefix, Path(spec.removeprefix(prefix)).resolve()


def _cell(s: dict) -> str:
    return (f"{figure(s['mAP@0.5'])} ({figure(s['mAP@0.5:0.95'])}), "
            f"{figure(s['AP50_ellipse'])} / {figure(s['AP50_rectangle'])}")


def table(rows: list[dict], seeds: list[int]) -> str:
    """The rows as a Markdown table: one line a checkpoint, one column a set, then the mean."""
    head = ["checkpoint"] + [f"seed {s}" for s in seeds] + ["mean mAP@0.5 (0.5:0.95)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        sets = [r["sets"][str(s)] for s in seeds]
        mean = [sum(s[k] for s in sets) / len(sets) for k in ("mAP@0.5", "mAP@0.5:0.95")]
        lines.append("| " + " | ".join([r["weights"]] + [_cell(s) for s in sets]
                                       + [f"{mean[0]:.3f} ({mean[1]:.3f})"]) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    from synthgen.atomic import write_json

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", nargs="+", required=True,
                        help="checkpoints (RUN/best.pt, or ultralytics:PATH.onnx), as synthgen eval takes them")
    parser.add_argument("--names", default=None, help="comma-separated, one a checkpoint (default: run folders)")
    parser.add_argument("--seeds", required=True, help="comma-separated render seeds, one set each")
    parser.add_argument("--meshes", type=Path, default=ROOT / "meshes", help="the library the sets show")
    parser.add_argument("-n", type=int, default=300, help="images of each set")
    parser.add_argument("--render-flags", default="", help="more `synthgen render` options, as one string")
    parser.add_argument("--out", type=Path, default=OUT, help="sets, scores and heldout.json go here")
    args = parser.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        sys.exit(f"error: --seeds {args.seeds!r} is not a comma-separated list of integers, such as 3838,3939")
    weights = [_weights(w) for w in args.weights]
    if missing := [path for _, path in weights if not path.is_file()]:
        sys.exit(f"error: --weights {missing[0]}: no such file; pass a run's best.pt")
    names = args.names.split(",") if args.names else [path.parent.name for _, path in weights]
    if len(names) != len(weights) or len(set(names)) < len(names):
        sys.exit(f"error: --names {','.join(names)}: give each checkpoint its own name (the scores' folders), "
                 f"{len(weights)} in all")
    out = args.out.resolve()
    sets = {s: heldout_set(out, args.meshes.resolve(), s, args.n, shlex.split(args.render_flags)) for s in seeds}
    rows = [{"weights": name, "path": prefix + str(path),
             "sets": {str(s): score(prefix + str(path), data, out / "eval" / f"{name}-{s}")
                      for s, data in sets.items()}}
            for name, (prefix, path) in zip(names, weights)]
    write_json(out / "heldout.json", {"meshes": str(args.meshes.resolve()), "images": args.n,
                                      "render_flags": args.render_flags, "backgrounds": BACKGROUNDS, "rows": rows})
    print(table(rows, seeds))
    return rows


if __name__ == "__main__":
    main()
