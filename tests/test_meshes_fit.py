"""Primitive fitting on synthetic scans with known parameters: random pose, 0.5 mm vertex noise,
holes, 1 % spike outliers. The right kind, sizes within 1 %, axes within 1 degree."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from synthgen.meshes.canonical import canonical_frame, stable_poses
from synthgen.meshes.fitting import best_kind, fit_all
from synthgen.meshes.primitive import labelled_faces


def scan_of(clean: trimesh.Trimesh, rng: np.random.Generator) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A scan-like copy of ``clean`` (metres, centred): dense, noisy, holed, 1 % spikes, random pose.

    Returns the mesh and ``R_src_true`` (the rotation applied)."""
    v, f = trimesh.remesh.subdivide_to_size(clean.vertices, clean.faces, max_edge=0.004)
    v = v + rng.normal(scale=0.0005, size=v.shape)
    spikes = rng.choice(len(v), size=len(v) // 100, replace=False)
    directions = rng.normal(size=(len(spikes), 3))
    lengths = rng.uniform(0.005, 0.03, (len(spikes), 1))
    v[spikes] += directions / np.linalg.norm(directions, axis=1, keepdims=True) * lengths
    mesh = trimesh.Trimesh(v, f, process=False)
    centres = mesh.triangles_center
    hole_centres = centres[rng.choice(len(centres), size=4, replace=False)]
    in_hole = (np.linalg.norm(centres[:, None] - hole_centres[None], axis=2) < 0.008).any(axis=1)
    mesh.update_faces(~in_hole)
    R = Rotation.random(random_state=rng).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.uniform(-0.5, 0.5, 3)
    mesh.apply_transform(T)
    return mesh, R


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two lines (sign-free), degrees."""
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), 0, 1))))


CASES = [
    ("cylinder", {"radius": 0.034, "height": 0.10}),  # soup can
    ("cylinder", {"radius": 0.045, "height": 0.04}),  # flat tin: caps outweigh the side
    ("box", {"extents": [0.16, 0.10, 0.06]}),
    ("box", {"extents": [0.12, 0.12, 0.05]}),  # square top: principal axes undetermined in-plane
    ("sphere", {"radius": 0.035}),
]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_synthetic_scan_fits_its_primitive(case):
    kind, dims = CASES[case]
    rng = np.random.default_rng([7, case])
    if kind == "cylinder":
        clean = trimesh.creation.cylinder(radius=dims["radius"], height=dims["height"], sections=128)
    elif kind == "box":
        clean = trimesh.creation.box(extents=dims["extents"])
    else:
        clean = trimesh.creation.icosphere(subdivisions=5, radius=dims["radius"])
    mesh, R_src_true = scan_of(clean, rng)

    fits = fit_all(mesh, np.random.default_rng(0))
    assert best_kind(fits) == kind, {k: f.relative_residual for k, f in fits.items()}
    fit = fits[kind]
    T_src_mesh, fitted = canonical_frame(fit)
    if kind == "cylinder":
        assert fitted["radius"] == pytest.approx(dims["radius"], rel=0.01)
        assert fitted["height"] == pytest.approx(dims["height"], rel=0.01)
        assert _angle_deg(T_src_mesh[:3, 2], R_src_true[:, 2]) < 1.0
    elif kind == "box":
        true_sorted = sorted(dims["extents"], reverse=True)
        assert fitted["extents"][0] >= fitted["extents"][1]
        assert fitted["extents"][2] == pytest.approx(min(dims["extents"]), rel=0.01)  # largest face down
        assert sorted(fitted["extents"], reverse=True) == pytest.approx(true_sorted, rel=0.01)
        # Each fitted edge direction lies within 1 degree of a true edge of the same length.
        for k in range(3):
            length = fitted["extents"][k]
            j = int(np.argmin([abs(length - e) for e in dims["extents"]]))
            if k < 2 and abs(dims["extents"][0] - dims["extents"][1]) < 1e-9:
                # square top: the in-plane axes may swap, but each must align with one true edge
                assert min(_angle_deg(T_src_mesh[:3, k], R_src_true[:, i]) for i in range(2)) < 1.0
            else:
                assert _angle_deg(T_src_mesh[:3, k], R_src_true[:, j]) < 1.0
    else:
        assert fitted["radius"] == pytest.approx(dims["radius"], rel=0.01)
    assert fit.residual_mm < 1.0  # noise is 0.5 mm per coordinate
    assert fit.confidence > 0.9


def test_canonical_mesh_sits_on_its_base():
    """The canonical transform puts the base at z = 0, centred, axis up (checked on the mesh itself)."""
    rng = np.random.default_rng(3)
    mesh, _ = scan_of(trimesh.creation.cylinder(radius=0.04, height=0.12, sections=128), rng)
    T_src_mesh, dims = canonical_frame(fit_all(mesh, np.random.default_rng(0))["cylinder"])
    canonical = mesh.copy()
    canonical.apply_transform(np.linalg.inv(T_src_mesh))
    v = canonical.vertices
    core = np.percentile(v, [2, 98], axis=0)  # ignore the spikes
    assert core[0, 2] == pytest.approx(0.0, abs=0.002) and core[1, 2] == pytest.approx(0.12, abs=0.002)
    assert np.abs(np.median(v[:, :2], axis=0)).max() < 0.002


@pytest.mark.parametrize("kind,dims", [("box", {"extents": [0.2, 0.1, 0.05]}),
                                       ("cylinder", {"radius": 0.03, "height": 0.2}),
                                       ("sphere", {"radius": 0.03})])
def test_stable_poses_rest_on_the_table(kind, dims):
    """Every resting pose puts the primitive's lowest point on z = 0, centred; the first is identity;
    probabilities sum to 1 and the largest face is the likeliest."""
    poses = stable_poses(kind, dims)
    assert np.allclose(poses[0]["T_rest_mesh"], np.eye(4))
    assert sum(p["probability"] for p in poses) == pytest.approx(1.0, abs=1e-5)
    if kind == "sphere":
        return
    faces = labelled_faces(kind, dims)
    if kind == "box":
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (0, 2)]) \
            * np.array(dims["extents"]) / 2
        assert len(poses) == 6 and poses[0]["probability"] == max(p["probability"] for p in poses)
        assert {f["name"] for f in faces} == {"+z", "-z", "+x", "-x", "+y", "-y"}
    else:
        r, h = dims["radius"], dims["height"]
        t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        ring = np.stack([r * np.cos(t), r * np.sin(t), np.zeros_like(t)], 1)
        corners = np.vstack([ring, ring + [0, 0, h]])
        assert poses[2]["probability"] > poses[0]["probability"]  # a tall tube lands on its side
    for pose in poses:
        T = np.asarray(pose["T_rest_mesh"])
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-7)
        rest = corners @ T[:3, :3].T + T[:3, 3]
        assert rest[:, 2].min() == pytest.approx(0.0, abs=1e-6)
        assert np.abs(rest[:, :2].min(axis=0) + rest[:, :2].max(axis=0)).max() < 1e-6
