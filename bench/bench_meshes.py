"""Mesh library: import + fit time per scan and size error against the YCB README's sizes, each
compared with trimesh's minimum-volume oriented bounding box on the same mesh; and the demo build."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from bench import SHARED, Row
from synthgen.meshes.canonical import canonical_frame
from synthgen.meshes.demo import DEMO_OBJECTS, demo
from synthgen.meshes.fitting import fit_all
from synthgen.meshes.library import import_mesh
from synthgen.meshes.load import load_source
from synthgen.meshes.primitive import primitive_size

YCB = SHARED / "ycb"
# Robust sizes from the YCB folder's README (mm), middle of the stated ranges.
README_MM = {"MasterChefCan": (101.0, 101.0, 139.0), "CrackerBox": (71.0, 163.0, 213.0),
             "GelatinBox": (29.0, 73.0, 89.0)}


def _size_error_mm(size_mm, reference_mm) -> float:
    return float(np.max(np.abs(np.sort(size_mm) - np.sort(reference_mm))))


def run() -> list[Row]:
    rows = []
    for name, reference in README_MM.items():
        path = YCB / name / "textured_simple_reoriented.obj"
        if not path.is_file():
            continue
        t0 = time.perf_counter()
        primitive = import_mesh(path, name).primitive
        fit_s = time.perf_counter() - t0
        mesh = load_source(path).mesh
        t0 = time.perf_counter()
        obb_mm = 1000 * mesh.bounding_box_oriented.primitive.extents
        obb_s = time.perf_counter() - t0
        fitted_mm = 1000 * primitive_size(primitive.kind, primitive.dimensions)
        rows.append(Row(f"{name}: load + fit all kinds + canonicalise", fit_s, "s", f"trimesh OBB alone {obb_s:.2f} s"))
        rows.append(Row(f"{name}: worst size error vs README", _size_error_mm(fitted_mm, reference), "mm",
                        f"trimesh OBB {_size_error_mm(obb_mm, reference):.1f} mm"))
    rows.append(_outlier_row())
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        built = demo(library=Path(tmp) / "meshes", seed=0)
        total = time.perf_counter() - t0
    rows.append(Row("demo library build (generate, write, import, fit)", total, "s", f"{len(built)} objects"))
    worst = max(float(np.max(np.abs(1000 * e.primitive.size_m / _generating_mm(o) - 1)))
                for e, o in zip(built, DEMO_OBJECTS))
    rows.append(Row("demo: worst relative size error vs generating parameters", 100 * worst, "%",
                    "acceptance: 1 %"))
    return rows


def _generating_mm(obj) -> np.ndarray:
    s = obj.size_mm
    return np.array({"cylinder": (s[0], s[0], s[-1]), "box": s, "sphere": (s[0],) * 3}[obj.kind], dtype=float)


def _outlier_row() -> Row:
    """A 68 x 100 mm can scanned with 0.5 mm noise and 1 % spike vertices (5-30 mm): size error."""
    rng = np.random.default_rng(0)
    can = trimesh.creation.cylinder(radius=0.034, height=0.1, sections=128)
    v, f = trimesh.remesh.subdivide_to_size(can.vertices, can.faces, max_edge=0.004)
    v = v + rng.normal(scale=0.0005, size=v.shape)
    spikes = rng.choice(len(v), size=len(v) // 100, replace=False)
    d = rng.normal(size=(len(spikes), 3))
    v[spikes] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.005, 0.03, (len(spikes), 1))
    mesh = trimesh.Trimesh(v, f)
    _, dims = canonical_frame(fit_all(mesh, np.random.default_rng(0))["cylinder"])
    fitted = 1000 * primitive_size("cylinder", dims)
    obb = 1000 * mesh.bounding_box_oriented.primitive.extents
    truth = (68.0, 68.0, 100.0)
    return Row("noisy can with 1 % spikes: worst size error", _size_error_mm(fitted, truth), "mm",
               f"trimesh OBB {_size_error_mm(obb, truth):.1f} mm")
