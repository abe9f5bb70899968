"""Bad input to ``detect``, ``eval``, ``train`` and ``grasp eval``: one ``error:`` line and exit code 2 with
nothing written, or one ``warning:`` line where the input is usable; and a grasp report that keeps the
records of an earlier plan apart."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_checks import error_line, invoke, warning_line
from grasp.report import write_report
from grasp.trials import Attempt
from library_objects import box_mesh, can_mesh, write_object
from synthgen.dataset.coco import CATEGORIES


def _photo(path: Path) -> Path:
    image = np.full((120, 160, 3), 90, np.uint8)
    cv2.ellipse(image, ((80, 60), (60, 40), 20), (40, 40, 220), -1)
    cv2.imwrite(str(path), image)
    return path


@pytest.mark.parametrize("conf", ["7", "-1"])
def test_detect_conf_must_be_a_score(tmp_path, conf):
    error_line(invoke("detect", _photo(tmp_path / "a.png"), "--weights", "classical", "--conf", conf,
                      "--out", tmp_path / "det"), f"--conf {conf}", "[0, 1]")
    assert not (tmp_path / "det").exists()


def test_detect_out_an_existing_file(tmp_path):
    (tmp_path / "taken").write_text("x")
    error_line(invoke("detect", _photo(tmp_path / "a.png"), "--weights", "classical", "--out", tmp_path / "taken"),
               "--out", "is a file")
    assert (tmp_path / "taken").read_text() == "x"


def test_detect_a_folder_skips_an_unreadable_image_and_goes_on(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    _photo(folder / "a.png")
    (folder / "b.jpg").write_bytes(b"junk")
    _photo(folder / "c.png")
    warning_line(invoke("detect", folder, "--weights", "classical", "--out", tmp_path / "det"),
                 "skipped 1 unreadable", "b.jpg", "drew the other 2")
    assert sorted(p.name for p in (tmp_path / "det").iterdir()) == ["a.png", "c.png"]


def test_detect_on_nothing_readable(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("a.jpg", "b.png"):
        (folder / name).write_bytes(b"junk")
    error_line(invoke("detect", folder, "--weights", "classical", "--out", tmp_path / "det"), "none of the 2 images")
    line = error_line(invoke("detect", folder / "a.jpg", "--weights", "classical", "--out", tmp_path / "det"),
                      "cannot read image", "a.jpg")
    assert "split" not in line  # a plain image is not part of a dataset split
    assert not (tmp_path / "det").exists()


def test_classical_detector_says_it_ignores_the_device(tmp_path):
    warning_line(invoke("detect", _photo(tmp_path / "a.png"), "--weights", "classical", "--device", "cuda",
                        "--out", tmp_path / "det"), "--device cuda is not used")


def _empty_test_split(folder: Path) -> Path:
    (folder / "annotations").mkdir(parents=True)
    doc = {"images": [], "annotations": [], "categories": CATEGORIES}
    (folder / "annotations" / "instances_test.json").write_text(json.dumps(doc))
    return folder


def test_eval_on_an_empty_split_writes_nothing(tmp_path):
    data = _empty_test_split(tmp_path / "ds")
    error_line(invoke("eval", "--weights", "classical", "--data", data, "--out", tmp_path / "ev"),
               "the test split holds no images", "--split")
    assert not (tmp_path / "ev").exists()


def test_eval_out_a_file(tmp_path):
    data = _empty_test_split(tmp_path / "ds")
    (tmp_path / "ev").write_text("x")
    error_line(invoke("eval", "--weights", "classical", "--data", data, "--out", tmp_path / "ev"), "is a file")


@pytest.mark.parametrize("args, words", [
    (["--lr", "-1"], ("--lr -1",)),
    (["--positive-iou", "0"], ("--positive-iou 0",)),
    (["--workers", "-3"], ("--workers -3",)),
    (["--out", "{file}"], ("is a file",)),
])
def test_train_flags_out_of_range(tmp_path, args, words):
    (tmp_path / "a_file").write_text("x")
    args = [a.format(file=tmp_path / "a_file") for a in args]
    error_line(invoke("train", "--data", tmp_path / "ds", "--epochs", "1", "--out", tmp_path / "run", *args), *words)
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------------------------------------
# grasp eval


def test_grasp_eval_with_objects_that_find_no_layout_is_one_line_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("SYNTHGEN_CACHE", str(tmp_path / "cache"))
    library = tmp_path / "meshes"
    write_object(library, "can", "cylinder", {"radius": 0.035, "height": 0.1}, can_mesh(), (200, 40, 40))
    for name in ("pasta", "spaghetti"):  # 1.2 m boxes: graspable across, but longer than the camera's view
        # (34 cm boxes no longer do: dense clutter packs three of them, touching, into the view)
        dims = {"extents": [1.2, 0.1, 0.1]}
        write_object(library, name, "box", dims, box_mesh(dims), (240, 200, 30))
    out = tmp_path / "grasp"
    error_line(invoke("grasp", "eval", "--perception", "oracle", "--quick", "--no-strips", "--library", library,
                      "--out", out), "cannot place", "in reach of the arm", "leave it out of the --library")
    assert not out.exists()


def _attempt(protocol: str, group: int, name: str, success: bool) -> dict:
    return Attempt(protocol, group, "cylinder", 0, name, success, "" if success else "slipped", "", 0.5, math.nan,
                   0.5, 0.0, 1, 2.0, 1.0).to_json()


def _record(folder: Path, key: dict, protocol: str, index: int, names: list[str], success: bool = True) -> None:
    record = {"key": key, "protocol": protocol, "index": index, "objects": names, "group_kind": "cylinder",
              "attempts": [_attempt(protocol, index, n, success) for n in names], "wall_s": 1.0}
    (folder / "records").mkdir(parents=True, exist_ok=True)
    (folder / "records" / f"{protocol}-{index:03d}.json").write_text(json.dumps(record))


def test_grasp_report_keeps_records_of_another_plan_apart(tmp_path, capsys):
    key = {"version": 1, "perception": "oracle", "depth_noise": "none", "seed": 0, "quick": True,
           "objects": ["can:can", "jar:jar"]}
    current = tmp_path / "oracle-none-quick"
    _record(current, key, "single", 0, ["can"])
    _record(current, key, "single", 1, ["jar"])
    _record(current, {**key, "objects": ["can:can", "jar:jar", "mug:mug"]}, "single", 2, ["mug"], success=False)
    same_plan = tmp_path / "oracle-zed-quick"
    _record(same_plan, {**key, "depth_noise": "zed"}, "single", 0, ["can"], success=False)
    other_seed = tmp_path / "detector-none-quick"
    _record(other_seed, {**key, "perception": "detector", "seed": 5}, "single", 0, ["jar"])

    summary = write_report(tmp_path, notes=[], current=current.name, key=key, trials={"single-000", "single-001"})
    assert (summary["single_trials"], summary["single_success"]) == (2, 2)  # the stale mug trial is not counted
    report = (tmp_path / "report.md").read_text()
    tables = report.split("## Left out")[0]
    assert "| oracle-none-quick | 2/2 (100.0 %)" in tables and "| oracle-zed-quick | 0/1" in tables
    assert "mug" not in tables and "detector-none-quick" not in tables
    left_out = report.split("## Left out")[1]
    assert "oracle-none-quick: 1 trial record(s) of an earlier run" in left_out
    assert "detector-none-quick: 1 of its 1 trial records were made with another seed" in left_out
    rows = (tmp_path / "trials.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 and not any("mug" in r or "detector" in r for r in rows)
    assert capsys.readouterr().err.count("warning: ") == 1
