"""The real YCB scans beside the checkout (../shared/data/ycb): sizes from that folder's README."""

from __future__ import annotations

from pathlib import Path

import pytest

from synthgen.errors import UserError
from synthgen.meshes.library import add, import_mesh, load_library

YCB = Path(__file__).resolve().parents[2] / "shared" / "data" / "ycb"
SCAN = "textured_simple_reoriented.obj"

pytestmark = pytest.mark.skipif(not (YCB / "MasterChefCan" / SCAN).is_file(),
                                reason=f"YCB scans not found at {YCB} (only beside the project's own checkout)")


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ycb") / "meshes"
    for name in ("MasterChefCan", "CrackerBox", "GelatinBox"):
        add(YCB / name / SCAN, name=name, library=folder)
    return {e.name: e.primitive for e in load_library(folder)}


def test_master_chef_can_is_a_cylinder_of_its_size(library):
    can = library["MasterChefCan"]
    assert can.kind == "cylinder"
    assert 100 <= 2000 * can.dimensions["radius"] <= 102
    assert 137 <= 1000 * can.dimensions["height"] <= 141


@pytest.mark.parametrize("name,readme_mm", [("CrackerBox", (71, 163, 213)), ("GelatinBox", (29, 73, 89))])
def test_boxes_match_the_readme_within_4_mm(library, name, readme_mm):
    box = library[name]
    assert box.kind == "box"
    fitted_mm = sorted(1000 * e for e in box.dimensions["extents"])
    assert fitted_mm == pytest.approx(sorted(readme_mm), abs=4.0)
    assert box.dimensions["extents"][2] == min(box.dimensions["extents"])  # resting on its largest face


def test_missing_texture_is_flagged(library):
    for primitive in library.values():
        assert primitive.texture == "missing"
        assert any("texture_map.png" in w for w in primitive.warnings)


@pytest.mark.parametrize("name", ["MustardBottle", "Banana"])
def test_non_primitives_are_refused(name):
    with pytest.raises(UserError, match=r"not a cylinder, box or sphere: its best fit, a \w+, leaves .* mm RMS"):
        import_mesh(YCB / name / SCAN, name)
