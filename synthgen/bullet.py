"""pybullet helpers shared by the grasp cell and scene settling: a client without chatter, collision hulls.

The C library prints its build time on import (to stderr) and ``argv[0]=`` on every connection (to
stdout), where it would interleave with the command line's output; :func:`connect` silences both.
"""

from __future__ import annotations

import numpy as np
import trimesh

from synthgen.c_output import c_output_silenced

__all__ = ["c_output_silenced", "connect", "is_concave", "quat_xyzw", "simplified_hull"]

with c_output_silenced():
    import pybullet
    from pybullet_utils import bullet_client


def connect() -> bullet_client.BulletClient:
    """A new DIRECT (no GUI) physics client."""
    with c_output_silenced():
        return bullet_client.BulletClient(connection_mode=pybullet.DIRECT)


#: A mesh is concave (the grasp cell decomposes it with V-HACD, shadows are cast by the mesh instead of
#: its hull) when more than CONCAVE_SHARE of its surface lies deeper inside its convex hull than
#: CONCAVE_DEPTH (5 mm or 3 % of its size): a cup's inside wall, a handle's gap.
CONCAVE_SHARE = 0.05
CONCAVE_DEPTH = (0.005, 0.03)
#: Collision hulls keep at most this many vertices (contact tests cost time linear in them).
MAX_HULL_VERTICES = 128


def simplified_hull(hull: trimesh.Trimesh, max_vertices: int = MAX_HULL_VERTICES) -> trimesh.Trimesh:
    """The hull of at most ``max_vertices`` of its vertices, spread by farthest-point sampling.

    A scan's hull has about a thousand vertices, and contact tests cost time linear in them; a 128-point
    hull of a 40 mm cylinder lies within a fraction of a millimetre of the full one.
    """
    pts = hull.vertices
    if len(pts) <= max_vertices:
        return hull
    chosen = [0]
    dist = np.linalg.norm(pts - pts[0], axis=1)
    for _ in range(max_vertices - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(pts - pts[chosen[-1]], axis=1))
    return trimesh.convex.convex_hull(pts[chosen])


def quat_xyzw(R: np.ndarray) -> list[float]:
    """pybullet's (x, y, z, w) quaternion of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()


def is_concave(mesh: trimesh.Trimesh, hull: trimesh.Trimesh) -> bool:
    """Whether enough of the surface lies deep inside the convex hull (works on open, non-watertight scans).

    Inside a convex hull the distance to its boundary is the smallest distance to a facet plane.
    """
    pts, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    offsets = np.einsum("fk,fk->f", hull.face_normals, hull.triangles[:, 0])
    depth = np.min(offsets[None, :] - pts @ hull.face_normals.T, axis=1)
    threshold = max(CONCAVE_DEPTH[0], CONCAVE_DEPTH[1] * float(np.max(mesh.extents)))
    return bool(np.mean(depth > threshold) > CONCAVE_SHARE)
