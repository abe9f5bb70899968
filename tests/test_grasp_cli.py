"""``synthgen grasp eval`` end to end on a tiny library, and ``synthgen backgrounds capture-sim``."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from grasp.evaluate import laid_out
from synthgen.atomic import write_json
from synthgen.cli import main
from synthgen.meshes.primitive import Primitive, labelled_faces
from grasp_fixtures import _cache  # noqa: F401 (pytest fixtures)


def _store(library, name, kind, dims, mesh, rgb):
    mesh.visual.vertex_colors = [*rgb, 255]
    folder = library / name
    folder.mkdir(parents=True)
    mesh.export(folder / "mesh.glb")
    poses = [{"T_rest_mesh": np.eye(4).tolist(), "probability": 1.0}]
    write_json(folder / "primitive.json",
               Primitive(name, kind, dims, labelled_faces(kind, dims), poses, 0.0, 1.0).to_json())


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    lib = tmp_path_factory.mktemp("meshes")
    for name, r, h, rgb in (("can", 0.033, 0.10, (200, 40, 40)), ("jar", 0.045, 0.08, (40, 160, 60))):
        m = trimesh.creation.cylinder(radius=r, height=h, sections=48)
        m.apply_translation([0, 0, h / 2])
        _store(lib, name, "cylinder", {"radius": r, "height": h}, m, rgb)
    box = trimesh.creation.box(extents=(0.14, 0.07, 0.08))
    box.apply_translation([0, 0, 0.04])
    _store(lib, "box", "box", {"extents": [0.14, 0.07, 0.08]}, box, (40, 60, 200))
    wide = trimesh.creation.box(extents=(0.30, 0.25, 0.05))
    wide.apply_translation([0, 0, 0.025])
    _store(lib, "tray", "box", {"extents": [0.30, 0.25, 0.05]}, wide, (200, 200, 60))
    return lib


def test_quick_oracle_eval_writes_report_and_csv_and_resumes(library, tmp_path):
    out = tmp_path / "grasp"
    args = ["grasp", "eval", "--perception", "oracle", "--quick", "--library", str(library), "--out", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "single 3/3" in result.output and "clutter groups 1/1" in result.output
    assert "feed 2/2 delivered" in result.output
    report = (out / "report.md").read_text()
    assert "| oracle-none-quick | 3/3 (100.0 %)" in report
    assert "tray (box): no steady resting pose" in report  # too wide for the gripper: left out, said so
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert len(rows) == 3 + 3 + 2 and all(r["success"] == "True" for r in rows)
    assert {r["protocol"] for r in rows} == {"single", "clutter", "feed"}
    assert "| oracle-none-quick | 3/3 (100.0 %) | 3/3 (100.0 %) | 1/1 | 3/3 (100.0 %) | 2/2 (100.0 %) |" in report
    records = sorted((out / "oracle-none-quick" / "records").glob("*.json"))
    before = [p.stat().st_mtime_ns for p in records]
    again = CliRunner().invoke(main, args)  # everything is done: nothing is rerun
    assert again.exit_code == 0, again.output
    assert [p.stat().st_mtime_ns for p in records] == before
    key = json.loads(records[0].read_text())["key"]
    assert key["perception"] == "oracle"
    # another setting on this plan draws the same scenes: it need not check their layouts again; another seed must
    assert laid_out(out, {**key, "perception": "detector", "depth_noise": "zed"}) == {p.stem for p in records}
    assert laid_out(out, {**key, "seed": 1}) == set() and laid_out(out, {**key, "quick": False}) == set()


def test_missing_checkpoint_is_one_line_error_and_writes_nothing(library, tmp_path):
    out = tmp_path / "grasp"
    result = CliRunner().invoke(main, ["grasp", "eval", "--perception", "detector", "--weights",
                                       str(tmp_path / "none.pt"), "--library", str(library), "--out", str(out)])
    assert result.exit_code == 2
    assert result.output.startswith("error: --weights") and result.output.count("\n") == 1
    assert not out.exists()


def test_capture_sim_backgrounds_are_seeded_views_of_the_cell(tmp_path):
    from grasp.backgrounds import capture_sim
    from synthgen.dataset.backgrounds import table_top_share

    a = capture_sim(tmp_path / "a", n=2, seed=3)
    b = capture_sim(tmp_path / "b", n=2, seed=3)
    assert [p.name for p in a] == ["sim-cell-000.jpg", "sim-cell-001.jpg"]
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    assert a[0].read_bytes() != a[1].read_bytes()
    assert table_top_share(tmp_path / "a") == 0.0  # marked as synthgen's drawings: render mixes no table tops in
    if "capture-sim" in main.commands["backgrounds"].commands:
        result = CliRunner().invoke(main, ["backgrounds", "capture-sim", "--out", str(tmp_path / "c"), "--n", "1"])
        assert result.exit_code == 0, result.output
        assert (tmp_path / "c" / "sim-cell-000.jpg").is_file()
