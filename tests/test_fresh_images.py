"""Fresh training images: ``render --more-train`` writes more images of a dataset's train split alone (its
train renders, backgrounds and distractors, never val's or test's), and ``synthgen train --fresh-images`` tops
a rendered dataset up with them, counting the render against its budget."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from detector.detect import load_checkpoint
from detector.fresh import IMAGES_PER_MINUTE, top_up, wanted_images
from synthgen.cli import main
from synthgen.dataset import writer
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.pipeline import ImageMaker
from synthgen.errors import UserError
from library_objects import write_render_inputs
from test_detector import make_toy_dataset

SMALL = dict(camera="custom", width=160, height=120, fx=150.0, distance="0.35:0.7", viewpoints=3,
             objects_per_image=(1, 3), split=(0.6, 0.2, 0.2), seed=5)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Ten images (six train) rendered by synthgen on six backgrounds, and their configuration."""
    root = write_render_inputs(tmp_path_factory.mktemp("inputs"), backgrounds=6)
    config = RenderConfig(meshes=root / "meshes", backgrounds=root / "backgrounds", out=root / "ds", n=10,
                          cache_dir=root / "cache", **SMALL)
    writer.render(config)
    return config


def _records(folder):
    return [json.loads(p.read_text()) for p in sorted((folder / "records").glob("*.json"))]


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_more_train_images_are_new_images_of_the_train_split_alone(dataset, tmp_path):
    data, setup_s = top_up([dataset.out], tmp_path / "run", "14", None)
    fresh = tmp_path / "run" / "fresh"
    assert data == [f"{dataset.out}:{6 / 14:.6f}", f"{fresh}:{8 / 14:.6f}"] and setup_s > 0
    summary = json.loads((fresh / "dataset.json").read_text())
    assert summary["counts"]["splits"]["train"]["images"] == 8
    assert [summary["counts"]["splits"][s]["images"] for s in ("val", "test")] == [0, 0]
    assert sorted(p.name for p in (fresh / "images" / "train").iterdir()) == [f"{i:06d}.jpg" for i in range(10, 18)]

    maker = ImageMaker(dataset)
    keys = {split: {maker.cache.key(name, e.viewpoint, e.lighting, e.appearance, e.stable_pose)
                    for name, bank in maker.banks[split].items() for e in bank}
            for split in ("train", "val", "test")}
    distractors = {split: {maker.cache.key(name, e.viewpoint, e.lighting, e.appearance, e.stable_pose)
                           for name, e in maker.distractor_banks[split]} for split in ("train", "val", "test")}
    original = json.loads((dataset.out / "dataset.json").read_text())["backgrounds"]
    records = _records(fresh)
    for record in records:
        assert record["split"] == "train" and record["background"] in original["train"]
        assert {a["sprite"] for a in record["annotations"]} <= keys["train"]
        assert set(record["distractors"]) <= distractors["train"]
    assert not (keys["train"] & (keys["val"] | keys["test"]))
    assert len({r["background"] for r in records}) > 1 and sum(len(r["annotations"]) for r in records) > 0
    old = {p.read_bytes() for p in (dataset.out / "images").rglob("*.jpg")}
    assert not old & {p.read_bytes() for p in (fresh / "images" / "train").iterdir()}, "new images, not copies"

    assert top_up([dataset.out], tmp_path / "run", "14", None)[0] == data  # resumed with its own count: done
    with pytest.raises(UserError, match="resume with --fresh-images 14"):
        top_up([dataset.out], tmp_path / "run", "16", None)  # a resumed run asking for another count
    again, _ = top_up([dataset.out], tmp_path / "again", "14", None)  # a seed's images are the same bytes
    assert [p.read_bytes() for p in sorted((tmp_path / "again" / "fresh" / "images").rglob("*.jpg"))] == \
           [p.read_bytes() for p in sorted((fresh / "images").rglob("*.jpg"))]


def test_auto_tops_up_budget_runs_in_proportion_to_the_budget():
    assert wanted_images("auto", 40 * 60) == 40 * IMAGES_PER_MINUTE == 11400
    assert wanted_images("auto", 20 * 60) == 5700
    assert wanted_images("auto", None) is None  # an --epochs run reads the data it was given
    assert wanted_images("0", 2400) is None and wanted_images("500", None) == 500
    with pytest.raises(UserError, match="--fresh-images"):
        wanted_images("many", 2400)


def test_train_tops_up_a_rendered_dataset_and_counts_the_render_against_its_budget(dataset, tmp_path):
    run = tmp_path / "run"
    result = _cli("train", "--data", dataset.out, "--out", run, "--img", 64, "--epochs", 1, "--batch", 2,
                  "--fresh-images", 12, "--width", 0.25)
    assert result.exit_code == 0, result.output
    ckpt = load_checkpoint(run / "last.pt")
    assert ckpt["args"]["data"] == [f"{dataset.out}:0.5", f"{run / 'fresh'}:0.5"]
    assert ckpt["history"][-1]["iterations"] == 6  # one pass over 6 + 6 images, two a batch
    assert len(list((run / "fresh" / "images" / "train").iterdir())) == 6
    plain = tmp_path / "plain"
    result = _cli("train", "--data", dataset.out, "--out", plain, "--img", 64, "--epochs", 1, "--batch", 2,
                  "--width", 0.25)
    assert result.exit_code == 0, result.output  # auto: an epochs run reads the dataset as it is
    assert not (plain / "fresh").exists() and load_checkpoint(plain / "last.pt")["history"][-1]["iterations"] == 3
    result = _cli("train", "--data", dataset.out, "--out", plain, "--img", 64, "--epochs", 2, "--batch", 2,
                  "--width", 0.25, "--fresh-images", 12, "--resume")
    assert result.exit_code == 0, result.output  # a run begun without fresh images resumes on its own data
    assert not (plain / "fresh").exists() and load_checkpoint(plain / "last.pt")["history"][-1]["iterations"] == 6

    from detector.train import train

    train([dataset.out], out=tmp_path / "timed", epochs=1, batch=2, img=64, width=0.25, setup_s=1000.0)
    assert load_checkpoint(tmp_path / "timed" / "last.pt")["schedule"]["spent_s"] > 1000.0


def test_a_bad_flag_is_refused_before_any_fresh_image_is_rendered(dataset, tmp_path):
    result = _cli("train", "--data", dataset.out, "--out", tmp_path / "run", "--img", 100, "--fresh-images", 12)
    assert result.exit_code == 2 and "multiple of 32" in result.output, result.output
    assert not (tmp_path / "run").exists()


def test_fresh_images_of_a_dataset_synthgen_did_not_render_are_refused_in_one_line(tmp_path):
    toy = make_toy_dataset(tmp_path / "toy", {"train": 2})
    result = _cli("train", "--data", toy, "--out", tmp_path / "run", "--epochs", 1, "--fresh-images", 50)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --fresh-images 50") and "--fresh-images 0" in lines[0]
    assert not (tmp_path / "run").exists()
    assert top_up([toy], tmp_path / "run", "auto", 2400) == ([toy], 0.0)  # auto: nothing to top up from


def test_more_train_scenes_stand_on_the_train_split_backgrounds(dataset, tmp_path):
    config = dataset.replace(mode="scene", n=4, out=tmp_path / "scenes")
    writer.render(config)
    writer.render(config.replace(out=tmp_path / "more", more_train=3))
    train_backgrounds = json.loads((config.out / "dataset.json").read_text())["backgrounds"]["train"]
    records = _records(tmp_path / "more")
    assert [r["file_name"] for r in records] == ["000004.jpg", "000005.jpg", "000006.jpg"]
    assert all(r["split"] == "train" and r["background"] in train_backgrounds for r in records)
