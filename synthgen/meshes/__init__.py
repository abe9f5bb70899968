"""The mesh library: scans fitted with a cylinder, box or sphere, stored canonically in ``meshes/NAME/``.

``load_library(dir)`` lists the stored objects; each :class:`LibraryEntry` carries its
:class:`Primitive` (the ``primitive.json`` record, schema in :mod:`synthgen.meshes.primitive`) and
loads its canonical mesh with ``entry.load_mesh()``.
"""

from synthgen.meshes.library import LibraryEntry, add, fit, load_library
from synthgen.meshes.primitive import Primitive

__all__ = ["LibraryEntry", "Primitive", "add", "fit", "load_library"]
