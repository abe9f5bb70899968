"""Random procedural cans and boxes: labelled objects generated as primitives, to mix into a user's library.

A detector trained on a few faithful packages learns those packages rather than "tops" (issue 13's A/B:
14 procedural demo objects, 0.359 real mAP; 9 textured YCB scans, 0.010). :func:`procedural_object`
draws a can (cylinder) or a box of household size with a random printed label: the demo library's
surfaces and label drawing (:func:`synthgen.meshes.demo.textured_mesh`) with random name, colours and
rounded edges, and no surface noise, so the primitive it is generated as is its label geometry exactly.

Sizes (mm, uniform), spanning the demo catalogue and the fitted sizes of the YCB scans in
``shared/data/ycb-textured`` (README table) with a little margin either way:

- cylinder diameter 50-110 (demo 53-90, YCB 67-103; the demo's 220 mm paint bucket left out), height
  30-250 (YCB tuna can 33, demo chip tube 250);
- box shortest edge 28-90 (YCB gelatin box 30 ... wood block 89), middle edge 50-230 (YCB foam brick 52,
  demo pie box 230), longest edge 75-280 (YCB foam brick 78, demo cereal box 280), each at least the one
  before.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh

from synthgen.meshes.canonical import stable_poses
from synthgen.meshes.demo import DemoObject, textured_mesh
from synthgen.meshes.primitive import Primitive, labelled_faces

CYLINDER_DIAMETER_MM, CYLINDER_HEIGHT_MM = (50.0, 110.0), (30.0, 250.0)
BOX_EDGES_MM = ((28.0, 90.0), (50.0, 230.0), (75.0, 280.0))  # shortest, middle, longest
EDGE_MM = (1.0, 2.5)  # radius of the rounded rims and edges
KINDS = ("cylinder", "box")
_LETTERS = "ABCDEFGHIJKLMNOPRSTUVWY"


@dataclass(frozen=True)
class ProceduralObject:
    """One generated can or box, used where a :class:`~synthgen.meshes.library.LibraryEntry` is: its
    ``name``, exact ``primitive``, mesh (built on first use from ``seed``) and digest."""

    name: str
    spec: DemoObject
    seed: tuple[int, ...]

    @cached_property
    def primitive(self) -> Primitive:
        if self.spec.kind == "cylinder":
            diameter, height = (v / 1000.0 for v in self.spec.size_mm)
            dims = {"radius": diameter / 2, "height": height}
        else:
            dims = {"extents": [v / 1000.0 for v in self.spec.size_mm]}
        return Primitive(self.name, self.spec.kind, dims, labelled_faces(self.spec.kind, dims),
                         stable_poses(self.spec.kind, dims), residual_mm=0.0, confidence=1.0, texture="ok",
                         source=f"procedural (seed {list(self.seed)})")

    def load_render_mesh(self) -> trimesh.Trimesh:
        """The textured mesh in the primitive's mesh frame (metres, base centred on the origin): a new copy
        each call, as a library entry's load is."""
        mesh = textured_mesh(self.spec, np.random.default_rng([*self.seed, 1]), noise_mm=0.0)
        mesh.apply_scale(0.001)
        mesh.apply_translation([0.0, 0.0, float(self.primitive.size_m[2]) / 2])
        return mesh

    def digest(self) -> str:
        """A hash of what decides the object's renders: its record and its mesh's geometry, UVs and texture
        (so a change to the drawing code misses the sprite cache, as an edited library object does)."""
        mesh = self.load_render_mesh()
        h = hashlib.sha256(json.dumps(self.record()).encode())
        for a in (mesh.vertices, mesh.faces, mesh.visual.uv, np.asarray(mesh.visual.material.image)):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    def record(self) -> dict:
        """What dataset.json says of the object."""
        return {"name": self.name, "kind": self.spec.kind, "size_mm": list(self.spec.size_mm),
                "label": self.spec.label, "seed": list(self.seed)}


def procedural_object(name: str, kind: str, seed) -> ProceduralObject:
    """A random ``kind`` (cylinder or box) object drawn from ``default_rng([*seed, 0])`` alone (its texture
    from ``[*seed, 1]``)."""
    seed = tuple(int(s) for s in np.atleast_1d(seed))
    rng = np.random.default_rng([*seed, 0])
    if kind == "cylinder":
        size = (rng.uniform(*CYLINDER_DIAMETER_MM), rng.uniform(*CYLINDER_HEIGHT_MM))
    else:
        short = rng.uniform(*BOX_EDGES_MM[0])
        middle = rng.uniform(max(short, BOX_EDGES_MM[1][0]), BOX_EDGES_MM[1][1])
        longest = rng.uniform(max(middle, BOX_EDGES_MM[2][0]), BOX_EDGES_MM[2][1])
        size = (longest, middle, short)  # x >= y, z the shortest: the mesh frame's box
    label = "".join(rng.choice(list(_LETTERS), int(rng.integers(3, 9))))
    colours = tuple(tuple(int(c) for c in rng.integers(0, 256, 3)) for _ in range(2))
    spec = DemoObject(name, kind, tuple(round(float(v), 2) for v in size), label, colours,
                      round(float(rng.uniform(*EDGE_MM)), 2), "glb")
    return ProceduralObject(name, spec, seed)
