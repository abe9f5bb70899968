"""``make bench-modes``: paste mode against scene mode (issue 13) -- the same objects, backgrounds and camera
rendered both ways, ``synthgen train``'s default recipe trained on each for the same wall-clock budget, side
by side, and both checkpoints scored on held-out sets of both kinds rendered with another seed, other
backgrounds and so other distractors. Writes ``runs/bench/modes/modes.json`` and prints the table; the
table of record is ``bench/MODES.md``. (Each mode's images/s is ``python -m bench dataset`` and ``scene``.)

``python -m bench.modes [--rows paste,scene] [--budget 40m] [-n 3000] [--heldout-n 300] [--seed 0]
[--parallel 2]``; ``--seed S`` trains the rows again from another seed on the same images (``runs/ROW-seedS``,
``modes-seedS.json``). :data:`ROWS` holds other render settings of the same user path to compare the same
way; ``--parallel 1`` trains each alone, with ``synthgen train``'s default processes, one after the other
(``runs/ROW-alone``, ``modes-ROW-ROW-alone.json``).

The inputs are the user path of the README's "Your own objects" where ``../shared`` has them: every scan
of ``../shared/data/ycb-textured`` through ``synthgen meshes add`` (the ten cans and boxes fit; the mug is
refused), ``synthgen backgrounds import ../shared/data/backgrounds-real``, and the held-out frames' camera
(640x480, fx 1067); else the demo library on demo backgrounds at the default camera. The held-out sets stand
the same objects on 16 procedural table tops of their own seed, which no training image used. Where
``../shared/data/real-dev`` is here, each checkpoint's tops found on its four real frames are counted too
(:mod:`bench.realdev`). Every step resumes: re-run the command after a stop.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from bench import SHARED
from bench.realdev import REAL_DEV, real_dev_tops
from bench.training import ROOT, eval_scores, figure, steps_trained, synthgen, train_then_score

OUT = ROOT / "runs" / "bench" / "modes"
MODES = ("paste", "scene")  # the held-out sets: one of each mode
ROWS = {  # a training set's name: its render flags beyond the user path's (the command's other defaults)
    "paste": ["--mode", "paste"],
    "scene": ["--mode", "scene"],
    "paste-256-views": ["--mode", "paste", "--viewpoints", "256"],  # bench/MODES.md, "Views per object"
}
RENDER_SEED, HELDOUT_SEED = 7, 404
HELDOUT_BACKGROUNDS = 16
USER_CAMERA = ["--camera", "custom", "--width", "640", "--height", "480", "--fx", "1067"]


def _inputs(out: Path) -> tuple[Path, Path, list[str], str]:
    """The library, the training backgrounds, the camera flags and a description of them, built in ``out`` once."""
    meshes, backgrounds = out / "meshes", out / "backgrounds"
    scans, photos = SHARED / "ycb-textured", SHARED / "backgrounds-real"
    if not (scans.is_dir() and photos.is_dir()):
        synthgen("meshes", "demo", "--library", str(meshes), "--if-empty")
        synthgen("backgrounds", "demo", "--out", str(backgrounds), "--if-empty")
        return meshes, backgrounds, [], "the demo library on demo backgrounds, the default camera"
    for scan in sorted(scans.glob("*/textured.obj")):  # as the README's loop: a scan that is no primitive is refused
        if not (meshes / scan.parent.name).is_dir():
            synthgen("meshes", "add", str(scan), "--name", scan.parent.name, "--library", str(meshes),
                      refused_ok=True)
    added = sorted(p.name for p in meshes.iterdir() if p.is_dir())
    if not any(backgrounds.glob("*.jpg")):
        synthgen("backgrounds", "import", str(photos), "--out", str(backgrounds))
    return (meshes, backgrounds, USER_CAMERA,
            f"the user path: {len(added)} YCB scans ({', '.join(added)}) on the real backgrounds, 640x480, fx 1067")


def _render(meshes: Path, backgrounds: Path, camera: list[str], out: Path, n: int, seed: int, flags: list[str],
            held_out: bool) -> Path:
    """Render (or resume) one dataset: a training set with the default splits, or a held-out test split."""
    split = ["--split", "0:0:1"] if held_out else []
    synthgen("render", "--meshes", str(meshes), "--backgrounds", str(backgrounds), "--out", str(out), "-n", str(n),
              "--seed", str(seed), "--workers", "2", *camera, *flags, *split)
    return out


def _table(rows: list[dict]) -> str:
    """The rows as the Markdown table of ``bench/MODES.md``."""
    head = (["trained on", "steps", "own test mAP@0.5"]
            + [f"held-out {m} mAP@0.5 (0.5:0.95), AP50 ellipse / rectangle" for m in MODES] + ["real-dev tops at 0.5"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["row"], f"{r['steps']:,}", figure(r["own test"]["mAP@0.5"])]
        for m in MODES:
            s = r[f"held-out {m}"]
            cells.append(f"{figure(s['mAP@0.5'])} ({figure(s['mAP@0.5:0.95'])}), {figure(s['AP50_ellipse'])} / "
                         f"{figure(s['AP50_rectangle'])}")
        real = r["real-dev"]
        cells.append(f"{real['found']} of {real['required']}, {real['strays']} strays" if real else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    from synthgen.atomic import write_json

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", default="paste,scene", help=f"training sets, comma-separated, of: {', '.join(ROWS)}")
    parser.add_argument("--budget", default="40m", help="each row's training budget (synthgen train --budget)")
    parser.add_argument("-n", type=int, default=3000, help="training images of each row")
    parser.add_argument("--heldout-n", type=int, default=300, help="images of each held-out set")
    parser.add_argument("--seed", type=int, default=0, help="training seed of every row (synthgen train --seed); "
                        "another seed trains and scores again on the same images, into runs/ROW-seedS")
    parser.add_argument("--out", type=Path, default=OUT, help="inputs, datasets, runs and modes.json go here")
    parser.add_argument("--parallel", type=int, choices=(1, 2), default=2,
                        help="2: two rows train at once, each on its own core with one thread; 1: each alone, "
                             "with synthgen train's default processes and threads")
    args = parser.parse_args(argv)
    names = args.rows.split(",")
    if unknown := [r for r in names if r not in ROWS]:
        sys.exit(f"error: unknown row {unknown[0]!r} in --rows; choose among {', '.join(ROWS)}")
    out = args.out.resolve()
    meshes, backgrounds, camera, what = _inputs(out)
    heldout_backgrounds = out / "heldout-backgrounds"
    synthgen("backgrounds", "demo", "--out", str(heldout_backgrounds), "--n", str(HELDOUT_BACKGROUNDS),
              "--seed", str(HELDOUT_SEED), "--if-empty")
    data = {r: _render(meshes, backgrounds, camera, out / "data" / r, args.n, RENDER_SEED, ROWS[r], False)
            for r in names}
    held_out = {m: _render(meshes, heldout_backgrounds, camera, out / "data" / f"heldout-{m}", args.heldout_n,
                           HELDOUT_SEED, ROWS[m], True) for m in MODES}
    sets = {"own test": None, **{f"held-out {m}": held_out[m] for m in MODES}}

    # runs trained alone are kept apart from those trained side by side (another machine, in effect)
    run_name = {r: r + ("-alone" if args.parallel == 1 else "") + (f"-seed{args.seed}" if args.seed else "")
                for r in names}

    def scores(row: str) -> list[tuple[Path, str, Path]]:
        return [(s or data[row], "test", out / "eval" / run_name[row] / name.replace(" ", "-"))
                for name, s in sets.items()]

    groups = [names[i:i + 2] for i in range(0, len(names), 2)] if args.parallel == 2 else [[r] for r in names]
    for group in groups:
        runs = [train_then_score(out / "runs" / run_name[r], data[r], ["--preset", "cpu", "--seed", str(args.seed)],
                                 args.budget, scores(r), core if args.parallel == 2 else None)
                for core, r in enumerate(group)]
        if any(r.wait() for r in runs):
            sys.exit("error: a training or its scoring failed (its command is printed above); re-run to resume it")
        print(f"{', '.join(group)} trained and scored; load average {os.getloadavg()[0]:.2f}", file=sys.stderr)
    rows = [{"row": r, "render_flags": ROWS[r], "steps": steps_trained(out / "runs" / run_name[r]),
             **{name: eval_scores(eval_dir) for (_, _, eval_dir), name in zip(scores(r), sets)},
             "real-dev": real_dev_tops(out / "runs" / run_name[r] / "best.pt") if REAL_DEV.is_dir() else None}
            for r in names]
    stem = ("modes" if names == ["paste", "scene"] else "modes-" + "-".join(names)) + ("-alone" if args.parallel == 1
                                                                                   else "")
    write_json(out / (f"{stem}.json" if args.seed == 0 else f"{stem}-seed{args.seed}.json"),
               {"inputs": what, "budget": args.budget, "parallel": args.parallel, "images": args.n,
                "heldout_images": args.heldout_n, "render_seed": RENDER_SEED, "training_seed": args.seed,
                "heldout_seed": HELDOUT_SEED, "rows": rows})
    print(f"{what}; {args.n} training images a row, {args.budget} each, training seed {args.seed}; held-out: "
          f"{args.heldout_n} images a mode, seed {HELDOUT_SEED}, on {HELDOUT_BACKGROUNDS} table tops of their own")
    print(_table(rows))
    return rows


if __name__ == "__main__":
    main()
