"""Fresh training images: a budget run tops up a small rendered dataset's train split before it trains.

In 40 minutes ``synthgen train`` reads 3,000 images about 50 times and learns them rather than generalising
from them: on ``make train``'s path 12,000 images read about 12 times scored held-out mAP@0.5 0.768-0.792
against 0.665-0.709 (``bench/ABLATION.md``). A user brings 3,000 (the scenes issue's user path). So when the
one ``--data`` was rendered by ``synthgen render``, training re-reads its command from ``dataset.json`` and
renders ``render --more-train`` images of it into ``OUT/fresh``: the same objects' train renders on the same
train backgrounds, in new layouts, crops, blends and camera effects, so val and test stay apart. Each batch
draws from the two folders in proportion to their train images (an epoch is one pass over both).

How many (``--fresh-images``): ``auto`` tops a budget run's train split up to :data:`IMAGES_PER_MINUTE` per
minute of its budget (``make train``'s 11,400 train images in its 40 minutes) for a paste-mode dataset; an
``--epochs`` run, a mix of datasets, a scene-mode dataset (about 20 images a second here: 9,000 would take a
fifth of the budget) or one not rendered by synthgen gets none. A number tops up to that many; 0 is off. The
render counts against the budget; a resumed run resumes it (the images of a seed are the same bytes).
"""

from __future__ import annotations

import json
import os
import shlex
import time
from pathlib import Path

from synthgen.errors import UserError, warn

IMAGES_PER_MINUTE = 285  # make train's 11,400 train images in its 40-minute budget
FOLDER = "fresh"


def wanted_images(fresh: str, budget_s: float | None) -> int | None:
    """The train images ``--fresh-images`` asks for: a number, ``None`` for off, ``auto`` per minute of a
    budget run (``budget_s``; ``None`` for an epochs run, which gets none)."""
    text = str(fresh).strip().lower()
    if text == "auto":
        return None if budget_s is None else round(IMAGES_PER_MINUTE * budget_s / 60)
    try:
        count = int(text)
    except ValueError:
        count = -1
    if count < 0:
        raise UserError(f"--fresh-images {fresh!r} must be auto, 0 (off) or the number of train images to top up to")
    return count or None


def render_command_config(dataset: Path):
    """The :class:`~synthgen.dataset.config.RenderConfig` that rendered ``dataset`` (its ``dataset.json``
    command, with the meshes and backgrounds it resolved) and its ``dataset.json``; ``None`` for a dataset
    'synthgen render' did not make, a UserError when its command would not make it again here."""
    import click

    from synthgen.dataset.cli import render_cmd, render_config

    try:
        summary = json.loads((dataset / "dataset.json").read_text())
        words = shlex.split(summary["command"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if words[:2] != ["synthgen", "render"]:
        return None
    try:
        options = render_cmd.make_context("render", words[2:]).params
    except click.ClickException as exc:
        raise UserError(f"{dataset}: its render command no longer parses ({exc.format_message()})") from None
    recorded = summary.get("config", {})
    options.update(meshes=Path(recorded.get("meshes", options["meshes"])),
                   backgrounds=Path(recorded.get("backgrounds", options["backgrounds"])), out=dataset)
    config = render_config(options)
    if config.more_train or config.fingerprint() != recorded:
        raise UserError(f"{dataset}: its render command, run here, would not make its images again "
                        "(another synthgen's, or a folder of --more-train images)")
    return config, summary


def _images_to_add(data: list, target: int, explicit: bool):
    """``(dataset, config)`` of the one rendered ``--data`` whose train split holds fewer than ``target``
    images, with ``more_train`` set to the difference; ``None`` when there is nothing ``auto`` (``explicit``
    false) should do; a UserError saying why an asked-for top-up, or a warranted one, cannot be made."""
    from detector.mixing import parse_data
    from synthgen.dataset.pipeline import ImageMaker
    from synthgen.dataset.writer import RUN_FILE

    sources = parse_data(data)
    if len(sources) > 1:
        if explicit:
            raise UserError("it tops up one --data, and several are given")
        return None
    dataset = sources[0].path
    rendered = render_command_config(dataset)
    if rendered is None:
        if explicit:
            raise UserError(f"{dataset} was not made by 'synthgen render' (no render command in its dataset.json)")
        return None
    config, summary = rendered
    have = summary["counts"]["splits"]["train"]["images"]
    if have >= target or (config.mode == "scene" and not explicit):
        return None
    try:
        recorded = json.loads((dataset / RUN_FILE).read_text())["inputs"]
        same = ImageMaker.check_inputs(config, quiet=True).digests() == recorded
    except (UserError, OSError, ValueError, KeyError):
        same = False
    if not same:
        raise UserError(f"{dataset}'s meshes or backgrounds ({config.meshes}, {config.backgrounds}) are gone or "
                        "changed since it was rendered, so no more images of it can be made")
    return dataset, config.replace(more_train=target - have)


def _check_resumable(folder: Path, more: int, target: int) -> None:
    """A UserError when ``folder`` already holds fresh images of another count (a run resumed with another
    ``--fresh-images``), in train's words rather than render's."""
    from synthgen.dataset.writer import RUN_FILE

    try:
        kept = json.loads((folder / RUN_FILE).read_text())["fingerprint"].get("more_train", 0)
    except (OSError, ValueError, KeyError, TypeError):
        return  # nothing started there (render's own checks judge anything else)
    if kept != more:
        raise UserError(f"{folder} holds {kept} fresh images, not the {more} that --fresh-images asks for now: "
                        f"resume with --fresh-images {target - more + kept}, or delete {folder}")


def top_up(data: list, out: Path, fresh: str, budget_s: float | None) -> tuple[list[str], float]:
    """``data`` (the ``--data`` values) with ``OUT/fresh`` added when ``--fresh-images`` asks for more train
    images than the one dataset holds (module docstring), and the seconds spent rendering them. A run in
    ``OUT`` that began without fresh images (``last.pt`` names no ``OUT/fresh``) is resumed on its own data."""
    from detector.detect import load_checkpoint
    from synthgen.dataset.writer import render

    started = time.perf_counter()
    folder = Path(out) / FOLDER
    last = Path(out) / "last.pt"
    if last.is_file() and not any(Path(spec.rpartition(":")[0]) == folder
                                  for spec in load_checkpoint(last, "cpu")["args"]["data"]):
        return list(data), 0.0
    target = wanted_images(fresh, budget_s)
    explicit = str(fresh).strip().lower() != "auto"
    try:
        found = None if target is None else _images_to_add(data, target, explicit)
    except UserError as exc:
        if explicit:
            raise UserError(f"--fresh-images {fresh}: {exc}; pass --fresh-images 0") from None
        warn(f"no fresh training images: {exc}")
        found = None
    if found is None:
        return list(data), 0.0
    dataset, config = found
    _check_resumable(folder, config.more_train, target)
    print(f"fresh images: {config.more_train} more train images of {dataset} in {folder}, {target} in all",
          flush=True)
    render(config.replace(out=folder, workers=len(os.sched_getaffinity(0))))  # a pinned run renders on its core
    share = config.more_train / target
    return [f"{dataset}:{1 - share:.6f}", f"{folder}:{share:.6f}"], time.perf_counter() - started
