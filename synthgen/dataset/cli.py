"""Command line of the dataset stage: ``render``, ``export``, ``validate``, ``show`` and ``backgrounds``.

Each command parses its flags and calls the function of the same name.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import click

from synthgen.dataset.ray_backend import DEFAULT_CHUNK
from synthgen.errors import UserError
from synthgen.options import SEED
from synthgen.render.viewpoints import DEFAULT_ROLL


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {text!r} must be WIDTHxHEIGHT in pixels, e.g. 960x720") from None
    return w, h


@click.command("render")
@click.option("--meshes", type=click.Path(path_type=Path), default=Path("meshes"), show_default=True,
              help="Mesh library (NAME/mesh + primitive.json).")
@click.option("--backgrounds", type=click.Path(path_type=Path), default=Path("backgrounds"), show_default=True,
              help="Folder of background images.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder to write (or resume).")
@click.option("-n", "n", type=int, default=300, show_default=True, help="Number of images.")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--workers", type=int, default=1, show_default=True, help="Processes; any count gives the same bytes.")
@click.option("--camera", default="default", show_default=True, help="default | zed-vga | zed-hd720 | d435 | custom.")
@click.option("--width", type=int, default=None, help="Image width (rescales a preset; required for custom).")
@click.option("--height", type=int, default=None, help="Image height.")
@click.option("--fx", type=float, default=None, help="Focal length in pixels (custom, or override).")
@click.option("--fy", type=float, default=None, help="Vertical focal length in pixels (defaults to fx).")
@click.option("--elevation", default="20:90", show_default=True,
              help="Camera elevation MIN:MAX, degrees above the table (from 20: a table seen from beside it).")
@click.option("--distance", default="0.4:1.2", show_default=True, help="Camera distance MIN:MAX, metres.")
@click.option("--roll", default=DEFAULT_ROLL, show_default=True,
              help="Camera roll MIN:MAX about its axis, degrees. The default is a camera held or mounted upright: "
                   "trained at any roll (-180:180, the default before), the user path's detector found fewer tops in "
                   "upright held-out images: mAP@0.5 0.309-0.351 against 0.396-0.432, two seeds (bench/ABLATION.md).")
@click.option("--objects-per-image", default="1:6", show_default=True, help="Objects pasted per image, MIN:MAX.")
@click.option("--max-overlap", type=float, default=0.3, show_default=True,
              help="Largest fraction of an object's silhouette another may cover.")
@click.option("--blend", default="mix", show_default=True, help="none | feather | poisson | motion | mix (per object).")
@click.option("--realism", default="on", show_default=True,
              help="Camera and material realism, each drawn per image or render: on, off, or a comma-separated "
                   "list of exposure, white-balance, vignetting, defocus, motion-blur, noise (shot + read), tone "
                   "(contrast, gamma), jpeg (quality 60-95), gloss (glossy lids, laminated cartons), dents (box "
                   "tops sagging, sides bowed in; labels unchanged), textures (half of each object's renders "
                   "painted with a random texture: a detector learns tops, not packages).")
@click.option("--no-augment", is_flag=True, help="No camera effects at all (JPEG at a fixed quality); material "
                                                 "effects stay as --realism says.")
@click.option("--appearance", default="random", show_default=True, help="random (material jitter) | fixed.")
@click.option("--image-format", default="jpg", show_default=True, help="jpg | png.")
@click.option("--split", default="0.8:0.1:0.1", show_default=True, help="TRAIN:VAL:TEST fractions.")
@click.option("--min-visible", type=float, default=0.6, show_default=True,
              help="Label a face only when at least this fraction of it is seen.")
@click.option("--partly-seen", type=click.Choice(["drop", "ignore"]), default="drop", show_default=True,
              help="A face seen, but less than --min-visible: drop: not labelled (a detection there counts as a "
                   "false positive); ignore: labelled and flagged ignore (COCO iscrowd: neither a target nor a "
                   "false positive, in training and evaluation), as 'synthgen import' labels real frames. "
                   "Measured once on make train's data, ignore lost 0.01 mAP@0.5 on held-out sets counted "
                   "either way (bench/ABLATION.md).")
@click.option("--viewpoints", type=int, default=64, show_default=True,
              help="Rendered views per object (each its own viewpoint, lights, material and resting pose) in the "
                   "largest split; each split renders its own, the others in proportion to their images.")
@click.option("--more-train", type=int, default=0, show_default=True,
              help="Write only N more train images, numbered after the -n images of the same command: drawn from "
                   "that dataset's train renders and backgrounds, so its val and test stay apart. Pass another "
                   "--out; 'synthgen train' renders them itself (--fresh-images).")
@click.option("--distractors", default="procedural", show_default=True,
              help="Unlabelled clutter pasted with the objects (occluding them), 1-3 per image in 60 % of the "
                   "images: procedural (bottles, fruit, tools, cables, paper, mugs; each split its own), none, a "
                   "folder of meshes (ones fitting a can or box are refused), or procedural,FOLDER.")
@click.option("--procedural-objects", type=float, default=0.0, show_default=True,
              help="Share (0-1) of the objects in each image that are random procedural cans and boxes (household "
                   "sizes, random printed labels, each split its own 32-object bank) instead of library objects; "
                   "0 = off. Measured once on the user path, 0.5 lost on held-out images of the same scans "
                   "(mAP@0.5 0.233 against 0.367) and on real-dev (bench/MODES.md).")
@click.option("--procedural-backgrounds", type=float, default=None,
              help="Share (0-1) of the images whose background is a procedural table top (wood, laminate, cloth, "
                   "desk; each split its own 24-top bank, kept under --cache-dir) instead of one of --backgrounds; "
                   "0 = off. Default: 0.5 for photos (on the user path, two training seeds: real photos of scenes it "
                   "never saw mAP@0.5 0.480 and 0.515 against 0.422 and 0.442 at 0, siblings of its training "
                   "photos 0.544 and 0.604 against 0.597 and 0.594), 0 when "
                   "synthgen drew every background ('backgrounds demo' or 'capture-sim': half more lost on "
                   "held-out demo images; bench/MODES.md).")
@click.option("--sprite-cache", type=click.Choice(["on", "off"]), default="on", show_default=True,
              help="off: render every object of every image (the naive pipeline; same output).")
@click.option("--cache-dir", type=click.Path(path_type=Path), default=Path(".cache/sprites"), show_default=True)
@click.option("--mode", type=click.Choice(["paste", "scene"]), default="paste", show_default=True,
              help="paste: sprites composited on backgrounds; scene: one settled 3D scene per image, shadows "
                   "on the photo's table.")
@click.option("--plain-photo", type=click.Choice(["backdrop", "texture"]), default="backdrop", show_default=True,
              help="Scene mode, a photo without a camera: the drawn camera's backdrop, or the table's texture.")
@click.option("--overwrite", is_flag=True, help="Delete an existing dataset in --out and start over.")
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: --workers processes here; ray: tasks on a Ray cluster (same output; pip install -e .[ray]).")
@click.option("--ray-address", default=None,
              help="Ray cluster to join: auto | ray://HOST:PORT (default: start a local Ray instance on all cores).")
@click.option("--ray-chunk", type=int, default=DEFAULT_CHUNK, show_default=True,
              help="Most images per Ray task (fewer on small runs, so every CPU gets work).")
def render_cmd(overwrite, backend, ray_address, ray_chunk, **options):
    """Render a labelled dataset of the mesh library on backgrounds: pasted sprites or whole scenes."""
    from synthgen.dataset.ray_backend import select_backend
    from synthgen.dataset.writer import render

    config = render_config(options)
    summary = render(config, command=shlex.join(["synthgen", *sys.argv[1:]]), overwrite=overwrite,
                     backend=select_backend(backend, ray_address, ray_chunk))
    counts = summary["counts"]
    ignored = f"; {counts['ignored']} more flagged ignore" if "ignored" in counts else ""
    click.echo(f"wrote {counts['images']} images with {sum(counts['per_class'].values())} labels to {config.out} "
               f"({', '.join(f'{k}: {v}' for k, v in counts['per_class'].items()) or 'no labels'}{ignored})")


def render_config(options: dict):
    """The :class:`~synthgen.dataset.config.RenderConfig` of ``synthgen render``'s parsed options (click's
    names), for the command itself and for :mod:`detector.fresh`, which re-reads a dataset's command."""
    from synthgen.dataset.config import RenderConfig, parse_int_range, parse_split

    o = options
    return RenderConfig(
        meshes=o["meshes"], backgrounds=o["backgrounds"], out=o["out"], n=o["n"], seed=o["seed"], workers=o["workers"],
        camera=o["camera"], width=o["width"], height=o["height"], fx=o["fx"], fy=o["fy"], elevation=o["elevation"],
        distance=o["distance"], roll=o["roll"],
        objects_per_image=parse_int_range(o["objects_per_image"], "--objects-per-image", 1, 64),
        max_overlap=o["max_overlap"], blend=o["blend"], augment=not o["no_augment"], appearance=o["appearance"],
        image_format=o["image_format"], split=parse_split(o["split"]), min_visible=o["min_visible"],
        partly_seen=o["partly_seen"], viewpoints=o["viewpoints"], more_train=o["more_train"],
        sprite_cache=o["sprite_cache"] == "on", cache_dir=o["cache_dir"], mode=o["mode"], plain_photo=o["plain_photo"],
        distractors=o["distractors"], realism=o["realism"], procedural_objects=o["procedural_objects"],
        procedural_backgrounds=o["procedural_backgrounds"])


@click.command("export")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--format", "format_", type=click.Choice(["dota", "yolo-obb"]), required=True)
def export_cmd(out, format_):
    """Write DOTA or YOLO-OBB labels (with an Ultralytics dataset YAML) for a rendered dataset."""
    from synthgen.dataset.export import export

    written = export(out, format_)
    click.echo(f"wrote {len(written)} {format_} files under {out}")


@click.command("validate")
@click.argument("out", type=click.Path(path_type=Path))
def validate_cmd(out):
    """Check that every image decodes, every label is well-formed and in bounds, and pycocotools loads."""
    from synthgen.dataset.validate import validate

    report = validate(out)
    if len(report.problems) > 1:  # the list is the report (stdout); the verdict is the one error line
        for problem in report.problems[:20]:
            click.echo(f"problem: {problem}")
    if report.problems:
        count = f"{len(report.problems)} problem{'s' if len(report.problems) > 1 else ''}"
        raise UserError(f"{out}: {count} (first: {report.problems[0]}); re-run the dataset's 'synthgen render' "
                        "command: it renders missing images again (delete broken ones first) and rewrites the "
                        "annotation files")
    click.echo(f"{out}: ok: {report.summary()}")


@click.command("show")
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--n", "n", type=int, default=16, show_default=True, help="Images on the sheet.")
@click.option("--out", "sheet", type=click.Path(path_type=Path), default=Path("sheet.png"), show_default=True,
              help="PNG to write.")
def show_cmd(out, n, sheet):
    """Draw a contact sheet: ellipses pink, rectangles yellow."""
    from synthgen.dataset.sheet import show

    click.echo(f"wrote {show(out, n, sheet)}")


@click.group("backgrounds")
def backgrounds():
    """Background images: procedural demo table tops, or captured photos and video."""


@backgrounds.command("demo")
@click.option("--out", type=click.Path(path_type=Path), default=Path("backgrounds"), show_default=True)
@click.option("--n", "n", type=int, default=24, show_default=True)
@click.option("--size", default="960x720", show_default=True, help="WIDTHxHEIGHT.")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--if-empty", is_flag=True, help="Do nothing when the folder already holds images.")
def backgrounds_demo(out, n, size, seed, if_empty):
    """Generate procedural table tops: wood grain, laminate, cloth, cluttered desk.

    Their JPEGs are marked as synthgen's drawings, so render mixes no more procedural tops in among them.
    """
    from synthgen.dataset.backgrounds import demo_backgrounds

    written = demo_backgrounds(out, n, _size(size), seed, if_empty)
    click.echo(f"wrote {len(written)} demo backgrounds to {out}" if written else f"{out} already holds backgrounds")


@backgrounds.command("import")
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=Path("backgrounds"), show_default=True)
@click.option("--short-side", type=int, default=720, show_default=True, help="Shrink so the short side is at most this.")
@click.option("--every", type=int, default=15, show_default=True, help="Video: sample every N-th frame.")
@click.option("--max-hamming", type=int, default=6, show_default=True,
              help="Near-duplicates: within this many dHash bits (video frames dropped, photos kept and named).")
@click.option("--limit", type=int, default=None, help="Keep at most this many new images.")
def backgrounds_import(source, out, short_side, every, max_hamming, limit):
    """Import captured backgrounds from a folder of photos or a video.

    Every readable photo is kept (photos with a shorter side under 128 px are refused; ones under 480 px
    are kept with a warning: renders upscale them, at most 2.5x). Near-duplicate video frames are dropped.
    """
    from synthgen.dataset.backgrounds import import_backgrounds

    written = import_backgrounds(source, out, short_side, every, max_hamming, limit)
    click.echo(f"imported {len(written)} backgrounds into {out}")


@backgrounds.command("capture-sim")
@click.option("--out", type=click.Path(path_type=Path), default=Path("backgrounds"), show_default=True)
@click.option("--n", "n", type=int, default=240, show_default=True,
              help="Views; 240 trained the cell's detector to grasp better than 48 (bench/GRASP.md).")
@click.option("--seed", type=SEED, default=0, show_default=True)
def backgrounds_capture_sim(out, n, seed):
    """Capture empty-table views from the grasp cell's camera (new lighting and table top each).

    Marked as synthgen's drawings, as demo table tops are: render mixes no procedural tops in among them.
    """
    from grasp.backgrounds import capture_sim

    written = capture_sim(out, n, seed)
    click.echo(f"captured {len(written)} simulated cell backgrounds into {out}")


COMMANDS = (render_cmd, export_cmd, validate_cmd, show_cmd, backgrounds)
