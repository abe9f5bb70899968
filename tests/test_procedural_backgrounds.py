"""``render --procedural-backgrounds SHARE``: procedural table tops mixed in among the photos, each split with
its own, recorded in ``dataset.json``, deterministic whether the tops are drawn afresh or read back; by default
half the images where the backgrounds are photos, none where synthgen drew them all."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from cli_checks import invoke
from library_objects import write_render_inputs
from synthgen.dataset import writer
from synthgen.dataset.backgrounds import demo_background, encode_jpeg, is_drawn, table_top_share
from synthgen.dataset.config import SPLITS, RenderConfig
from synthgen.dataset.pipeline import ImageMaker

SMALL = dict(camera="custom", width=160, height=120, fx=150.0, distance="0.45:0.8", viewpoints=4,
             objects_per_image=(1, 2), split=(0.6, 0.2, 0.2), n=20, seed=5)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The can and the box, and demo table tops saved again by OpenCV: photos, as far as render can tell."""
    root = write_render_inputs(tmp_path_factory.mktemp("inputs"))
    for path in (root / "backgrounds").iterdir():
        cv2.imwrite(str(path), cv2.imread(str(path)))
    return root


def _config(inputs, out, cache, **changes) -> RenderConfig:
    return RenderConfig(**{**SMALL, "meshes": inputs / "meshes", "backgrounds": inputs / "backgrounds", "out": out,
                           "cache_dir": cache, **changes})


def _images(out) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted((out / "images").rglob("*")) if p.is_file()}


def _backgrounds_used(out) -> dict[str, list[str]]:
    return {split: [im["background"] for im in
                    json.loads((out / "annotations" / f"instances_{split}.json").read_text())["images"]]
            for split in SPLITS}


def test_share_outside_0_1_is_one_line_error_and_nothing_on_disk(inputs, tmp_path):
    out = tmp_path / "out"
    result = invoke("render", "--meshes", inputs / "meshes", "--backgrounds", inputs / "backgrounds", "--out", out,
                    "-n", "2", "--procedural-backgrounds", "1.5")
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: --procedural-backgrounds"), lines
    assert not out.exists()


def test_half_the_images_on_their_own_splits_table_tops_and_the_same_bytes_from_a_fresh_cache(inputs, tmp_path):
    photos = {p.name for p in (inputs / "backgrounds").iterdir()}
    config = _config(inputs, tmp_path / "mixed", tmp_path / "cache")  # the default share, 0.5
    summary = writer.render(config)
    assert summary["config"]["procedural_backgrounds"] == 0.5 and "--procedural-backgrounds 0.5" in summary["command"]
    listed = json.loads((config.out / "dataset.json").read_text())["backgrounds"]
    used = _backgrounds_used(config.out)
    tops = {split: [name for name in listed[split] if name not in photos] for split in SPLITS}
    for split in SPLITS:
        assert tops[split] and all(name.startswith(f"procedural-5-{split}-") for name in tops[split])
        assert set(used[split]) <= set(listed[split])       # each image on its own split's backgrounds
    assert len({name for split in SPLITS for name in tops[split]}) == sum(len(t) for t in tops.values())
    on_tops = sum(name in tops[split] for split in SPLITS for name in used[split])
    assert 0 < on_tops < SMALL["n"]                         # both kinds of background, about half and half
    # The tops are drawn from the seed alone: a fresh cache writes the same files, the images are the same bytes.
    again = config.replace(out=tmp_path / "again", cache_dir=tmp_path / "fresh-cache")
    writer.render(again)
    assert _images(again.out) == _images(config.out)


def test_share_zero_writes_no_tops_and_lists_only_the_photos(inputs, tmp_path):
    config = _config(inputs, tmp_path / "plain", tmp_path / "cache", n=5, procedural_backgrounds=0.0)
    summary = writer.render(config)
    assert "--procedural-backgrounds 0.0" in summary["command"]  # said, as the default is not 0
    photos = {p.name for p in (inputs / "backgrounds").iterdir()}
    listed = json.loads((config.out / "dataset.json").read_text())["backgrounds"]
    assert {name for names in listed.values() for name in names} <= photos
    assert not (tmp_path / "cache" / "table-tops").exists()


def test_scene_mode_stands_objects_on_table_tops_too(inputs, tmp_path):
    config = _config(inputs, tmp_path / "scene", tmp_path / "cache", mode="scene", procedural_backgrounds=1.0, n=2,
                     split=(1, 0, 0))
    writer.render(config)
    assert all(name.startswith("procedural-5-train-") for name in _backgrounds_used(config.out)["train"])


def test_the_mark_of_a_drawn_background_leaves_its_pixels_and_travels_with_the_file(tmp_path):
    img = demo_background("wood", (96, 64), np.random.default_rng(0))
    (tmp_path / "drawn.jpg").write_bytes(encode_jpeg(img, drawn=True))
    (tmp_path / "photo.jpg").write_bytes(encode_jpeg(img))
    shutil.copy(tmp_path / "drawn.jpg", tmp_path / "renamed.jpg")
    assert is_drawn(tmp_path / "drawn.jpg") and is_drawn(tmp_path / "renamed.jpg")
    assert not is_drawn(tmp_path / "photo.jpg")
    assert np.array_equal(cv2.imread(str(tmp_path / "drawn.jpg")), cv2.imread(str(tmp_path / "photo.jpg")))


def test_default_share_is_0_on_demo_table_tops_and_half_once_a_photo_is_among_them(inputs, tmp_path):
    drawn = tmp_path / "drawn"
    write_render_inputs(drawn)  # `backgrounds demo`'s tops, marked
    config = _config(inputs, tmp_path / "on-demo", tmp_path / "cache", backgrounds=drawn / "backgrounds", n=5)
    assert table_top_share(drawn / "backgrounds") == 0.0 and config.procedural_backgrounds == 0.0
    summary = writer.render(config)
    assert "--procedural-backgrounds 0.0" in summary["command"]
    assert not (tmp_path / "cache" / "table-tops").exists()
    shutil.copy(next((inputs / "backgrounds").iterdir()), drawn / "backgrounds" / "a-photo.jpg")
    mixed = _config(inputs, tmp_path / "x", tmp_path / "cache", backgrounds=drawn / "backgrounds")
    assert mixed.procedural_backgrounds == 0.5


def test_photos_smaller_than_the_images_are_warned_of_only_when_photos_are_used(inputs, tmp_path, capsys):
    larger = dict(width=320, height=240)  # the photos are 200x150: renders would upscale them
    ImageMaker.check_inputs(_config(inputs, tmp_path / "a", tmp_path / "cache", **larger))
    assert "upscaled" in capsys.readouterr().err
    ImageMaker.check_inputs(_config(inputs, tmp_path / "b", tmp_path / "cache", procedural_backgrounds=1.0, **larger))
    assert "upscaled" not in capsys.readouterr().err  # every image stands on a table top
