"""``render --partly-seen ignore``: faces seen, but less than ``--min-visible``, are written flagged ignore
beside exactly the labels ``drop`` writes, in both modes; the dataset records and refuses to mix the two;
and training's augmentation lets such labels leave the canvas."""

from __future__ import annotations

import json

import numpy as np
import pytest

from detector.data import Augmentation, prepare
from synthgen.dataset import coco, writer
from synthgen.dataset.config import RenderConfig
from synthgen.errors import UserError
from library_objects import write_render_inputs

SMALL = dict(camera="custom", width=160, height=120, fx=150.0, distance="0.35:0.7", viewpoints=4,
             objects_per_image=(3, 6), split=(1.0, 0.0, 0.0), min_visible=0.9, seed=11)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return write_render_inputs(tmp_path_factory.mktemp("inputs"))


def _render(inputs, out, **changes) -> dict:
    fields = dict(SMALL, meshes=inputs / "meshes", backgrounds=inputs / "backgrounds", out=out, n=12,
                  cache_dir=inputs / "cache")
    fields.update(changes)
    return writer.render(RenderConfig(**fields))


def _annotations(out) -> dict[str, list[dict]]:
    doc = json.loads((out / "annotations" / "instances_train.json").read_text())
    names = {im["id"]: im["file_name"] for im in doc["images"]}
    per_image: dict[str, list[dict]] = {name: [] for name in names.values()}
    for a in doc["annotations"]:
        per_image[names[a["image_id"]]].append({k: v for k, v in a.items() if k not in ("id", "image_id")})
    return per_image


@pytest.mark.parametrize("mode", ["paste", "scene"])
def test_ignore_adds_flagged_partly_seen_faces_to_the_labels_of_drop(inputs, tmp_path, mode):
    dropped = _render(inputs, tmp_path / "drop", mode=mode)
    flagged = _render(inputs, tmp_path / "ignore", mode=mode, partly_seen="ignore")
    images = [sorted((tmp_path / kind / "images").rglob("*.*")) for kind in ("drop", "ignore")]
    assert [[p.read_bytes() for p in files] for files in images] == [[p.read_bytes() for p in images[0]]] * 2
    plain, with_ignored = _annotations(tmp_path / "drop"), _annotations(tmp_path / "ignore")
    extra = []
    for image, labels in with_ignored.items():
        kept = [a for a in labels if not coco.is_ignored(a)]
        assert kept == plain[image]
        extra += [a for a in labels if coco.is_ignored(a)]
    assert extra, "some face is seen less than --min-visible 0.9"
    assert all(0 < a["visibility"] < 0.9 and a["iscrowd"] == 1 for a in extra)
    assert all(a["visibility"] >= 0.9 for labels in plain.values() for a in labels)
    assert flagged["counts"]["ignored"] == len(extra) and "ignored" not in dropped["counts"]
    assert flagged["counts"]["per_class"] == dropped["counts"]["per_class"], "counts are of the labels kept"


def test_a_dataset_rendered_one_way_is_not_resumed_the_other(inputs, tmp_path):
    _render(inputs, tmp_path / "ds", n=2, partly_seen="ignore")
    with pytest.raises(UserError, match="partly_seen"):
        _render(inputs, tmp_path / "ds", n=2)
    _render(inputs, tmp_path / "other", n=2)
    with pytest.raises(UserError, match="partly_seen"):
        _render(inputs, tmp_path / "other", n=2, partly_seen="ignore")


def test_augmentation_may_push_only_ignored_labels_off_the_canvas():
    image = np.zeros((120, 160, 3), np.uint8)
    # a label as large as the image: keeping it on the canvas forbids any zoom-in or shift
    labels = np.array([[0, 79.5, 59.5, 160.0, 120.0, 0.0], [1, 40.0, 30.0, 10.0, 8.0, 0.0]])
    aug = Augmentation(scale=(1.2, 1.25), flips=False)

    def matrices(ignore):
        return [prepare(image, labels, 160, np.random.default_rng(s), aug, (160, 128), ignore)[2] for s in range(8)]

    bound = matrices(None)
    assert all(A[0, 0] <= 1.0 + 1e-9 for A in bound), "the large label caps the zoom"
    free = matrices(np.array([True, False]))
    assert all(A[0, 0] >= 1.2 - 1e-9 for A in free), "flagged ignore, it no longer does"
    for A in free:  # the small label stays wholly on the canvas
        x, y = A[:, :2] @ labels[1, 1:3] + A[:, 2]
        assert 0 <= x - 6.25 and x + 6.25 <= 159 and 0 <= y - 5 and y + 5 <= 127
