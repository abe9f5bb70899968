"""The demo library: it builds through `add`, every object re-fits to its generating parameters,
textures survive export, and `list`, `show` and `demo --if-empty` work on it."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from synthgen.cli import main
from synthgen.meshes.demo import DEMO_OBJECTS, demo
from synthgen.meshes.library import load_library
from synthgen.meshes.primitive import primitive_size


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demo") / "meshes"
    built = demo(library=folder, seed=0)
    assert [e.name for e in built] == [o.name for o in DEMO_OBJECTS]
    return folder


def test_demo_covers_the_catalogue():
    kinds = [o.kind for o in DEMO_OBJECTS]
    assert kinds.count("cylinder") >= 6 and kinds.count("box") >= 6 and kinds.count("sphere") >= 1
    aspects = [o.size_mm[1] / o.size_mm[0] for o in DEMO_OBJECTS if o.kind == "cylinder"]
    assert min(aspects) < 0.6 and max(aspects) > 3  # flat tins to a tall tube


@pytest.mark.parametrize("obj", DEMO_OBJECTS, ids=[o.name for o in DEMO_OBJECTS])
def test_every_demo_object_refits_its_generating_parameters(library, obj):
    entry = {e.name: e for e in load_library(library)}[obj.name]
    p = entry.primitive
    assert p.kind == obj.kind and not p.forced and not p.warnings
    generating = {"cylinder": lambda s: (s[0], s[0], s[1]), "box": lambda s: s, "sphere": lambda s: (s[0],) * 3}
    # within 1 % (or 0.75 mm: three times the demo's surface-noise amplitude, whose peaks the envelope,
    # the scan's measured extents, includes)
    assert 1000 * primitive_size(p.kind, p.dimensions) == pytest.approx(generating[obj.kind](obj.size_mm),
                                                                         rel=0.01, abs=0.75)
    assert p.units == {"source": "mm", "scale_to_m": 0.001, "guessed": True}
    assert p.residual_mm < 0.6 and p.confidence > 0.95
    mesh = entry.load_mesh()
    lo, hi = mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=0.001)  # base on z = 0 ...
    assert np.abs(lo[:2] + hi[:2]).max() < 0.002  # ... centred on the axis
    if obj.file_format in ("obj", "glb"):
        assert p.texture == "ok"
        texture = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
        assert texture.std() > 20  # a drawn label, not a flat colour
    elif obj.file_format == "ply":
        assert mesh.visual.kind == "vertex" and len(np.unique(mesh.visual.vertex_colors, axis=0)) >= 2
    else:
        assert p.texture == "none"


def test_demo_library_has_six_cylinders_and_six_boxes_the_gripper_can_take(library):
    from grasp.gripper import Gripper
    from grasp.trials import graspable

    kinds = [e.primitive.kind for e in load_library(library) if graspable(e.primitive, Gripper().stroke)]
    assert kinds.count("cylinder") >= 6 and kinds.count("box") >= 6


def test_list_show_and_if_empty(library, tmp_path):
    runner = CliRunner()
    listed = runner.invoke(main, ["meshes", "list", "--library", str(library)])
    assert listed.exit_code == 0
    rows = listed.stdout.strip().splitlines()[2:]
    assert sorted(r.split("|")[0].strip() for r in rows) == sorted(o.name for o in DEMO_OBJECTS)

    before = {p: p.stat().st_mtime_ns for p in library.rglob("*")}
    skipped = runner.invoke(main, ["meshes", "demo", "--if-empty", "--library", str(library)])
    assert skipped.exit_code == 0 and "skipped" in skipped.stdout
    assert {p: p.stat().st_mtime_ns for p in library.rglob("*")} == before
    refused = runner.invoke(main, ["meshes", "demo", "--library", str(library)])
    assert refused.exit_code == 2 and "--force" in refused.output

    out = tmp_path / "soup.png"
    shown = runner.invoke(main, ["meshes", "show", "soup_can", "--out", str(out), "--library", str(library)])
    assert shown.exit_code == 0, shown.output
    image = cv2.imread(str(out))
    green = (image[..., 1] > 150) & (image[..., 0] < 90) & (image[..., 2] < 90)
    magenta = (image[..., 2] > 180) & (image[..., 0] > 180) & (image[..., 1] < 90)
    b, g, r = (image[..., k].astype(int) for k in range(3))
    red_label = (r > 80) & (r > 2 * g) & (r > 2 * b)  # the soup label's red, however shaded
    assert green.sum() > 200 and magenta.sum() > 200 and red_label.sum() > 1000


def test_primitive_json_is_the_documented_record(library):
    record = json.loads((library / "chip_tube" / "primitive.json").read_text())
    assert list(record) == ["schema", "name", "kind", "dimensions", "faces", "stable_poses", "residual_mm",
                            "confidence", "forced", "units", "texture", "mesh_file", "render_mesh", "source",
                            "warnings"]
    render = record["render_mesh"]  # a demo mesh is within the render budget: the renderer draws it whole
    assert render["file"] == record["mesh_file"] and render["faces"] == render["source_faces"] <= render["max_faces"]
    top = {f["name"]: f for f in record["faces"]}["top"]
    assert top["centre"][2] == pytest.approx(record["dimensions"]["height"], abs=1e-6)
    assert top["radius"] == record["dimensions"]["radius"]
    assert len(record["stable_poses"]) == 3 and record["stable_poses"][2]["probability"] > 0.5  # a tube lies down
