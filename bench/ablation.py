"""``make bench-ablation``: the recipe's ablation -- each row one change of ``synthgen train``'s flags,
trained for the same wall-clock budget on the same data and scored by ``synthgen eval`` on a held-out
split (another seed, other backgrounds); writes ``runs/bench/ablation/ablation.json`` and prints the table.

``python -m bench.ablation --data DS --heldout H [--budget 20m] [--rows base,img320,...] [--parallel 2]``

With ``--parallel 2`` two rows train at once, each pinned to its own core with one torch thread, so
that both see the same machine; rows that ran together compare best. A budget run's length in steps
depends on the machine's speed, so the table records each row's steps and the load as it ended.
:data:`ROWS` are the rows measured so far; the table of record is in ``bench/ABLATION.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from bench.training import steps_trained, train_then_score

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "runs" / "bench" / "ablation"
SQUARE = ["--no-rect"]  # the rows measured before --rect became the default
TERMS = ["--box-loss", "terms"]  # the rows measured before --box-loss probiou became the default
ONE_ANCHOR_SET = ["--positive-iou", "0.5", "--no-anchor-fit"]  # the rows measured before --positive-iou 0.35
FP32 = ["--no-mixed-precision"]  # the rows measured before bf16 became the default
STATIC = ["--fresh-images", "0"]  # the rows measured before a small dataset was topped up by default
BATCH8 = ["--batch", "8"]  # the rows measured before batch 16 (at twice the rate) became the default
ROWS = {  # name: the flags that differ from today's default recipe
    "img416-sgd": ["--img", "416", "--no-ema", *SQUARE, *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "img320-sgd": ["--img", "320", "--no-ema", *SQUARE, *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "img320-sgd-ema": ["--img", "320", *SQUARE, *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "img320-adamw-ema": ["--img", "320", "--optimizer", "adamw", "--lr", "1e-3", *SQUARE, *TERMS, *ONE_ANCHOR_SET,
                         *FP32, *STATIC, *BATCH8],
    "img256-sgd-ema": ["--img", "256", *SQUARE, *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "neighbour-cells": ["--neighbour-cells", *SQUARE, *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "neighbour-cells-iou-objectness": ["--neighbour-cells", "--iou-objectness", *SQUARE, *TERMS, *ONE_ANCHOR_SET,
                                       *FP32, *STATIC, *BATCH8],
    "iou-objectness": ["--iou-objectness", *SQUARE, *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "rect-neck-residual": ["--head-residual", "neck", *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "rect-fused-residual": [*TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "square-neck-residual": ["--no-rect", "--head-residual", "neck", *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "cosine-schedule": ["--lr-schedule", "cosine", *TERMS, *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "probiou-box-loss": [*ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "mosaic": ["--mosaic", "0.5", *ONE_ANCHOR_SET, *FP32, *STATIC, *BATCH8],
    "positive-iou-0.35": ["--no-anchor-fit", *FP32, *STATIC, *BATCH8],
    "anchor-fit": [*FP32, *STATIC, *BATCH8],
    "lr-2e-2": ["--lr", "2e-2", *FP32, *STATIC, *BATCH8],
    "positive-iou-0.25": ["--positive-iou", "0.25", *FP32, *STATIC, *BATCH8],
    "img320": ["--img", "320", *FP32, *STATIC, *BATCH8],
    "bf16": [*STATIC, *BATCH8],
    "bf16-seed1": ["--seed", "1", *STATIC, *BATCH8],
    "fp32-seed1": [*FP32, "--seed", "1", *STATIC, *BATCH8],
    "fresh-images": [*BATCH8],
    "batch-16": [],
}


def _row(name: str) -> dict:
    """The figures of one finished row."""
    m = json.loads((OUT / f"{name}-eval" / "eval.json").read_text())
    per = m["per_class"]
    return {"row": name, "flags": " ".join(ROWS[name]), "steps": steps_trained(OUT / name),
            "mAP@0.5": m["mAP@0.5"], "mAP@0.5:0.95": m["mAP@0.5:0.95"],
            **{f"{k}@{c}": per[c][f"AP@{k[2:]}"] for c in ("ellipse", "rectangle") for k in ("AP0.5", "AP0.5:0.95")}}


def main(argv: list[str] | None = None) -> list[dict]:
    from synthgen.atomic import write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT / "datasets" / "train")
    parser.add_argument("--heldout", type=Path, default=None,
                        help="default: the split bench_detector renders into runs/bench/heldout")
    parser.add_argument("--split", choices=("val", "test"), default="test")
    parser.add_argument("--budget", default="20m")
    parser.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, of: {', '.join(ROWS)}")
    parser.add_argument("--parallel", type=int, choices=(1, 2), default=2)
    args = parser.parse_args(argv)
    names = args.rows.split(",")
    bad = [n for n in names if n not in ROWS] + [str(p) for p in (args.data, args.heldout) if p and not p.is_dir()]
    if args.heldout is None and not bad:
        from bench.bench_detector import _heldout

        args.heldout = _heldout()  # rendered once into runs/bench/heldout
        bad += [] if args.heldout else ["meshes/ (empty: run `make dataset`)"]
    if bad:
        print(f"error: unknown rows or missing folders: {', '.join(bad)}; rows are {', '.join(ROWS)}, and --data "
              "and --heldout must be rendered datasets", file=sys.stderr)
        sys.exit(2)
    OUT.mkdir(parents=True, exist_ok=True)
    for k in range(0, len(names), args.parallel):
        group = names[k:k + args.parallel]
        runs = [train_then_score(OUT / n, args.data.resolve(), ROWS[n], args.budget,
                                 [(args.heldout.resolve(), args.split, OUT / f"{n}-eval")],
                                 core if args.parallel > 1 else None) for core, n in enumerate(group)]
        if any(r.wait() for r in runs):
            sys.exit("error: a row failed (its command is printed above); re-run to resume it")
        print(f"rows {', '.join(group)} done; load average {os.getloadavg()[0]:.2f}", file=sys.stderr)
    table = [_row(n) for n in names]
    write_json(OUT / "ablation.json", {"budget": args.budget, "data": str(args.data), "heldout": str(args.heldout),
                                       "split": args.split, "rows": table})
    keys = list(table[0])
    print(" | ".join(keys))
    for r in table:
        print(" | ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()))
    return table


if __name__ == "__main__":
    main()
