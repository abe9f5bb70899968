"""``render --procedural-objects SHARE``: random procedural cans and boxes mixed into the library, labelled
exactly, each split with its own, deterministic and resumable like the rest."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from cli_checks import invoke
from library_objects import write_render_inputs
from synthgen.dataset import writer
from synthgen.dataset.config import RenderConfig
from synthgen.dataset.pipeline import ImageMaker
from synthgen.meshes.procedural import BOX_EDGES_MM, CYLINDER_DIAMETER_MM, CYLINDER_HEIGHT_MM
from synthgen.render.sprites import resting_pose

SMALL = dict(camera="custom", width=160, height=120, fx=150.0, distance="0.45:0.8", viewpoints=4,
             objects_per_image=(1, 3), split=(0.6, 0.2, 0.2), n=10, seed=4)
CLI_SMALL = ["--camera", "custom", "--width", "160", "--height", "120", "--fx", "150", "--distance", "0.45:0.8",
             "--viewpoints", "4", "-n", "4"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return write_render_inputs(tmp_path_factory.mktemp("inputs"))


def _config(inputs, out, **changes) -> RenderConfig:
    return RenderConfig(**{**SMALL, "meshes": inputs / "meshes", "backgrounds": inputs / "backgrounds", "out": out,
                           "cache_dir": inputs / "cache", **changes})


def _annotations(out) -> dict[str, list[dict]]:
    return {split: json.loads((out / "annotations" / f"instances_{split}.json").read_text())["annotations"]
            for split in ("train", "val", "test")}


def _images(out) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted((out / "images").rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def mixed(inputs, tmp_path_factory):
    out = tmp_path_factory.mktemp("mixed") / "half"
    writer.render(_config(inputs, out, procedural_objects=0.5))
    return out


def test_share_outside_0_1_is_one_line_error_and_nothing_on_disk(inputs, tmp_path):
    out = tmp_path / "out"
    for share in ("1.5", "-0.1", "nan"):
        result = invoke("render", "--meshes", inputs / "meshes", "--backgrounds", inputs / "backgrounds",
                        "--out", out, *CLI_SMALL, "--procedural-objects", share)
        lines = result.stderr.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1, result.output
        assert lines[0].startswith("error: --procedural-objects") and "[0, 1]" in lines[0], lines
        assert not out.exists()


def test_share_half_mixes_both_kinds_and_each_split_has_its_own_objects(mixed):
    summary = json.loads((mixed / "dataset.json").read_text())
    assert summary["config"]["procedural_objects"] == 0.5 and "--procedural-objects 0.5" in summary["command"]
    banks = summary["procedural_objects"]
    names = {split: {o["name"] for o in objects} for split, objects in banks.items()}
    assert len(names["train"]) == 32 and 2 <= len(names["val"]) < 32
    used = {split: {a["object"] for a in annotations} for split, annotations in _annotations(mixed).items()}
    assert used["train"] & {"can", "box"} and used["train"] & names["train"]  # both kinds occur
    for split in ("train", "val", "test"):
        assert used[split] <= names[split] | {"can", "box"}, split  # a split pastes only its own
    for split in ("val", "test"):  # drawn from other seeds: no object, size or label in common with train's
        for what in ("name", "seed", "size_mm", "label"):
            train = {json.dumps(o[what]) for o in banks["train"]}
            assert not train & {json.dumps(o[what]) for o in banks[split]}, (split, what)
    for o in banks["train"]:  # household sizes, cans and boxes in turn
        size = o["size_mm"]
        if o["kind"] == "cylinder":
            assert CYLINDER_DIAMETER_MM[0] <= size[0] <= CYLINDER_DIAMETER_MM[1]
            assert CYLINDER_HEIGHT_MM[0] <= size[1] <= CYLINDER_HEIGHT_MM[1]
        else:
            assert size == sorted(size, reverse=True)
            assert all(lo <= v <= hi for v, (lo, hi) in zip(size[::-1], BOX_EDGES_MM))
    assert {o["kind"] for o in banks["train"]} == {"cylinder", "box"}


def test_same_seed_gives_the_same_images_fresh_or_resumed(inputs, mixed, tmp_path):
    again = tmp_path / "again"
    writer.render(_config(inputs, again, procedural_objects=0.5, sprite_cache=False))  # every sprite rendered now
    assert _images(again) == _images(mixed)
    victim = sorted((again / "images" / "train").iterdir())[2]
    victim.unlink()
    (again / writer.RECORDS / f"{int(victim.stem):06d}.json").unlink()
    writer.render(_config(inputs, again, procedural_objects=0.5))  # resumes the missing image
    assert _images(again) == _images(mixed)


def _face_pixels(sprite, camera, viewpoint, primitive, stable_pose, face) -> np.ndarray:
    """Sprite pixels whose rendered surface point (from the render's depth) lies on ``face``'s plane
    within 0.5 mm: the face as rendered, found without the label."""
    T_world_obj = resting_pose(primitive, stable_pose)
    target = (T_world_obj @ [0.0, 0.0, primitive.size_m[2] / 2, 1.0])[:3]
    frame = camera.posed(viewpoint.T_world_cam(target))
    v, u = np.nonzero(sprite.depth > 0)
    z = sprite.depth[v, u].astype(np.float64)
    uv1 = np.column_stack([u + sprite.crop_origin_px[0], v + sprite.crop_origin_px[1], np.ones_like(z)])
    p_cam = (uv1 @ np.linalg.inv(frame.K).T) * z[:, None]
    T_obj_cam = np.linalg.inv(T_world_obj) @ frame.T_world_cam
    p_obj = p_cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
    on_plane = np.abs((p_obj - face["centre"]) @ np.asarray(face["normal"])) < 0.0005
    mask = np.zeros(sprite.depth.shape, bool)
    mask[v[on_plane], u[on_plane]] = True
    return mask


def test_share_one_labels_only_procedural_objects_each_matching_its_rendered_face(inputs, tmp_path):
    config = _config(inputs, tmp_path / "all", procedural_objects=1.0, n=6)
    summary = writer.render(config)
    procedural = {o["name"] for objects in summary["procedural_objects"].values() for o in objects}
    annotations = [a for split in _annotations(config.out).values() for a in split]
    assert annotations and {a["object"] for a in annotations} <= procedural
    # Each face labelled in the sprites of a can and a box the images pasted, against the face as rendered.
    maker = ImageMaker(config)
    checked, ious = set(), []
    for name in sorted({a["object"] for a in annotations}):
        primitive = maker.entries[name].primitive
        if primitive.kind in checked:
            continue
        for entry in maker.banks["train"].get(name, []):
            if entry.appearance.sag_m or entry.appearance.squeeze:
                continue  # a dented box (--realism dents): its label is the box's as made, by design
            sprite = maker.cache.get(name, entry.viewpoint, entry.lighting, entry.appearance, entry.stable_pose)
            for label in sprite.faces:
                if label.visible_fraction < 0.95 or label.area_px < 200:
                    continue
                face = next(f for f in primitive.faces if f["name"] == label.name)
                rendered = _face_pixels(sprite, maker.camera, entry.viewpoint, primitive, entry.stable_pose, face)
                labelled = np.zeros(rendered.shape, np.uint8)
                cv2.fillPoly(labelled, [np.round(label.polygon_px * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
                labelled = labelled.astype(bool)
                iou = (rendered & labelled).sum() / (rendered | labelled).sum()
                v, u = np.nonzero(rendered)
                # The flat part of the face is its label less the rounded rim (1-2.5 mm): a little smaller.
                ious.append(iou)
                assert iou > 0.8 and (rendered & ~labelled).sum() <= 0.03 * rendered.sum(), (name, label.name, iou)
                assert math.dist((u.mean(), v.mean()), label.rbox[:2]) < 0.6, (name, label.name)
                checked.add(primitive.kind)
    assert checked == {"cylinder", "box"}
    print(f"faces checked: {len(ious)}, IoU min {min(ious):.3f} median {np.median(ious):.3f}")


def test_scene_mode_mixes_procedural_objects_deterministically(inputs, tmp_path):
    config = _config(inputs, tmp_path / "scene", mode="scene", procedural_objects=1.0, n=2, split=(1, 0, 0))
    summary = writer.render(config)
    names = {o["name"] for o in summary["procedural_objects"]["train"]}
    annotations = _annotations(config.out)["train"]
    assert annotations and {a["object"] for a in annotations} <= names
    again = config.replace(out=tmp_path / "again")
    writer.render(again)
    assert _images(again.out) == _images(config.out)
