"""What makes the simulated cell look like a real one: a table top from captured photos, distractors on it.

A trial draws its scenery from its own generator: the table top is a random view of one of the
captured backgrounds (:func:`synthgen.dataset.backgrounds.sample_background`; ``grasp eval --backgrounds
DIR``), or without photos one of the procedural tops ``backgrounds demo`` draws (wood, laminate, cloth) --
never the plain colour every trial once shared; ``backgrounds capture-sim`` draws the same tops, so its
views are views of the trial scenes. Then 1-3 distractors stand on the table: things the robot must
neither take for a can or a box nor touch (a marker pen, a stone, a tape roll), procedural meshes in
random colours. No ball: the datasets label a sphere's outline as an ellipse (:mod:`synthgen.render.labels`),
so the detector is taught to find balls, and one on the table was taken for a target in 14 of the 31
single-object failures of detector mode (r1 checkpoint, ZED depth). The light is drawn per trial as
before (:meth:`grasp.camera.CellLighting.sample`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from synthgen.dataset.backgrounds import BackgroundSet, demo_background, sample_background

TABLE_KINDS = ("wood", "laminate", "cloth")
TEXTURE_SIZE = (800, 600)  # px for the 1.2 x 0.9 m mat on the table (grasp.cell.MAT_SIZE)
DISTRACTORS_PER_TRIAL = (1, 3)
DISTRACTOR_DENSITY = 600.0  # kg/m^3


@dataclass(frozen=True)
class Distractor:
    """A non-target object: render and collision mesh files, mass, centre of mass (its own frame)."""

    name: str
    visual_file: Path
    collision_file: Path
    mass: float
    centroid: tuple[float, float, float]
    radius: float  # of its footprint circle about its origin (m)


def distractor_meshes() -> dict[str, trimesh.Trimesh]:
    """The procedural distractors, each resting on z = 0 in its own frame."""
    pen = trimesh.creation.capsule(height=0.12, radius=0.007, count=[16, 16])
    pen.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    stone = trimesh.convex.convex_hull(np.random.default_rng(7).normal(0, 1, (40, 3)) * [0.018, 0.013, 0.008])
    tape = trimesh.creation.annulus(r_min=0.025, r_max=0.045, height=0.025, sections=48)
    out = {}
    for name, mesh in (("marker_pen", pen), ("stone", stone), ("tape_roll", tape)):
        mesh.apply_translation([0, 0, -mesh.bounds[0][2]])
        out[name] = mesh
    return out


def prepare_distractors(root: Path | None = None) -> list[Distractor]:
    """Write (once, cached like the library objects') each distractor's render and convex collision mesh."""
    from grasp.cell import prepare_object

    out = []
    for name, mesh in distractor_meshes().items():
        mesh.visual.vertex_colors = [200, 200, 200, 255]
        # convex hulls: the fingers never reach into a tape roll's hole, and V-HACD would cost 20 s a cache
        obj = prepare_object(f"distractor-{name}", None, mesh, density=DISTRACTOR_DENSITY, root=root, decompose=False)
        radius = float(np.max(np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1])))
        out.append(Distractor(name, obj.visual_file, obj.collision_file, obj.mass,
                              tuple(float(c) for c in mesh.convex_hull.center_mass), radius))
    return out


@dataclass
class Scenery:
    """The table photos (``None``: procedural tops) and the distractors a trial draws from."""

    photos: BackgroundSet | None = None
    distractors: tuple[Distractor, ...] = ()

    @classmethod
    def make(cls, backgrounds: str | Path | None = None, distractors: bool = True) -> "Scenery":
        photos = BackgroundSet.scan(Path(backgrounds)) if backgrounds is not None else None
        return cls(photos, tuple(prepare_distractors()) if distractors else ())

    def describe(self) -> dict:
        """What a record's key holds of the scenery: the photos (names) and the distractors."""
        photos = None if self.photos is None else sorted(p.name for p in self.photos.paths)
        return {"table_photos": photos, "distractors": [d.name for d in self.distractors]}

    def table_texture(self, rng: np.random.Generator) -> np.ndarray:
        """A table top (BGR) drawn from ``rng``."""
        if self.photos is not None:
            return sample_background(self.photos, TEXTURE_SIZE, rng)
        return demo_background(TABLE_KINDS[int(rng.integers(len(TABLE_KINDS)))], TEXTURE_SIZE, rng)

