"""Bounded memory for long renders: every per-process cache holds at most a stated number of bytes.

A render worker keeps five caches -- decoded backgrounds, render assets (meshes with their textures),
GL meshes, the geometry procedural textures paint, and sprites ready to composite -- and each grows
with what the library and the background folder hold unless bounded. The budgets below add up, with
the process itself (Python, numpy, OpenCV, the OSMesa context and one frame's buffers, about 0.5 GB), to
:data:`WORKER_BUDGET_BYTES` per worker, whatever the library holds; ``tests/test_memory.py`` renders a
textured scan and checks that resident memory stops growing, and ``bench memory`` measures the peak.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Callable, Generic, Hashable, TypeVar

import numpy as np
import trimesh

MiB = 1 << 20

#: What one render worker may hold resident (the promise; the budgets below keep it).
WORKER_BUDGET_BYTES = 1536 * MiB
#: Decoded background photos (BGR uint8).
BACKGROUND_BUDGET_BYTES = 256 * MiB
#: Render assets: canonical meshes and their textures, as loaded from the library.
ASSET_BUDGET_BYTES = 192 * MiB
#: GL-ready meshes (a styled copy of an asset for one appearance, texture included).
GL_MESH_BUDGET_BYTES = 96 * MiB
#: The geometry procedural textures paint (an asset subdivided, its normals), kept per asset.
PAINTABLE_BUDGET_BYTES = 32 * MiB
#: Sprites kept ready to composite (pixels, depth and face masks).
SPRITE_BUDGET_BYTES = 256 * MiB

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class BoundedCache(Generic[K, V]):
    """A least-recently-used map holding at most ``budget_bytes`` of values (``size_of`` measures one).

    A single value larger than the budget is returned but not kept.
    """

    def __init__(self, budget_bytes: int, size_of: Callable[[V], int]):
        self.budget_bytes = int(budget_bytes)
        self._size_of = size_of
        self._items: OrderedDict[K, tuple[V, int]] = OrderedDict()
        self.bytes = 0

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: K) -> bool:
        return key in self._items

    def values(self) -> list[V]:
        """The values kept, least recently used first."""
        return [value for value, _ in self._items.values()]

    def get(self, key: K, make: Callable[[], V]) -> V:
        """The value of ``key``: kept, or made now by ``make()`` and kept within the budget."""
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key][0]
        value = make()
        size = int(self._size_of(value))
        if size <= self.budget_bytes:
            self._items[key] = (value, size)
            self.bytes += size
            while self.bytes > self.budget_bytes:
                _, (_, dropped) = self._items.popitem(last=False)
                self.bytes -= dropped
        return value


def array_bytes(*arrays) -> int:
    """Bytes held by numpy arrays (``None`` counts nothing)."""
    return sum(int(a.nbytes) for a in arrays if isinstance(a, np.ndarray))


def mesh_bytes(mesh: trimesh.Trimesh) -> int:
    """Bytes of a mesh: vertices, faces, UVs or colours, and its texture image at full size."""
    total = array_bytes(mesh.vertices, mesh.faces)
    visual = mesh.visual
    if visual.kind == "texture":
        total += array_bytes(getattr(visual, "uv", None))
        material = visual.material
        for image in (getattr(material, "image", None), getattr(material, "baseColorTexture", None)):
            if image is not None:
                total += image.width * image.height * len(image.getbands())
    elif visual.kind in ("vertex", "face"):
        total += array_bytes(getattr(visual, "vertex_colors", None) if visual.kind == "vertex"
                             else getattr(visual, "face_colors", None))
    return total
