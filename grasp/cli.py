"""``synthgen grasp ...``: thin click commands over :mod:`grasp` functions of the same names."""

from __future__ import annotations

from pathlib import Path

import click

from grasp.camera import DEPTH_NOISE_MODELS
from grasp.perception import DEFAULT_WEIGHTS, PERCEPTION_MODES
from synthgen.options import SEED


@click.group()
def grasp() -> None:
    """Simulated grasp trials: a pybullet UR5 cell that detects, grasps and hands over objects."""


@grasp.command("eval")
@click.option("--perception", type=click.Choice(PERCEPTION_MODES), default="detector", show_default=True,
              help="Detections from the trained network, or ground-truth labels (separates perception from control).")
@click.option("--depth-noise", type=click.Choice(DEPTH_NOISE_MODELS), default="none", show_default=True,
              help="Registered depth as rendered, or with a ZED-like stereo error model (noise ~ z^2, holes).")
@click.option("--quick", is_flag=True, help="A small subset: 3 single picks, one clutter group of 3, one feed of 2.")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--weights", type=click.Path(path_type=Path), default=None,
              help="Detector checkpoint (default runs/cell/best.pt, `make cell-train`'s; 'classical' for the OpenCV "
                   "baseline).")
@click.option("--library", type=click.Path(file_okay=False, path_type=Path), default=Path("meshes"),
              show_default=True, help="Mesh library folder.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("runs/grasp"),
              show_default=True, help="Report folder (report.md, trials.csv, one folder per setting).")
@click.option("--no-strips", is_flag=True, help="Do not render an image strip per failure.")
@click.option("--no-refit", is_flag=True,
              help="Keep a box top as perceived instead of refitting it from depth (what the detector alone gives).")
@click.option("--tuning", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Detector thresholds from `synthgen grasp tune` (default OUT/tuning.json).")
@click.option("--backgrounds", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Captured table photos for the table top (default: procedural wood, laminate and cloth tops).")
def eval_command(perception, depth_noise, quick, seed, weights, library, out, no_strips, no_refit, tuning,
                 backgrounds) -> None:
    """Run the paper's grasp protocol (single objects, dense clutter) and write the report."""
    from grasp.evaluate import eval_

    s = eval_(library=library, out=out, perception=perception, depth_noise=depth_noise, quick=quick, seed=seed,
              weights=weights, strips=not no_strips, refit=not no_refit, tuning=tuning, backgrounds=backgrounds)
    click.echo(f"{s['setting']}: single {s['single_success']}/{s['single_trials']}, "
               f"clutter groups {s['clutter_succeeded']}/{s['clutter_groups']}, "
               f"feed {s['feed_delivered']}/{s['feed_appeared']} delivered, "
               f"{s['wall_s']:.0f} s of trials; report {out / 'report.md'}")


@grasp.command("tune")
@click.option("--weights", type=click.Path(path_type=Path), default=DEFAULT_WEIGHTS, show_default=True,
              help="Detector checkpoint whose score thresholds are chosen.")
@click.option("--seed", "seeds", type=SEED, multiple=True, help="A tuning seed (repeat; default 1000 and 1001); "
              "`grasp eval` refuses these seeds.")
@click.option("--quick", is_flag=True, help="The quick subset of each tuning seed's scenes.")
@click.option("--library", type=click.Path(file_okay=False, path_type=Path), default=Path("meshes"),
              show_default=True, help="Mesh library folder.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=Path("runs/grasp"),
              show_default=True, help="Where tuning.json goes (the report folder `grasp eval` reads it from).")
@click.option("--backgrounds", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Captured table photos, as `grasp eval --backgrounds` will use.")
def tune_command(weights, seeds, quick, library, out, backgrounds) -> None:
    """Choose the detector's score threshold per shape on tuning seeds (never the evaluation's)."""
    from grasp.tuning import TUNING_SEEDS, tune

    t = tune(weights, library, out, tuple(seeds) or TUNING_SEEDS, quick, backgrounds)
    click.echo(f"thresholds on seeds {t['tuning_seeds']} ({t['looks']} looks): "
               + ", ".join(f"{s} {t['conf'][s]:.2f} (F1 {t['f1'][s]:.3f})" for s in t["conf"])
               + f"; {out / 'tuning.json'}")
