"""Rendering: cameras, viewpoints, lights and materials, the pyrender/OSMesa back-end, exact labels
and the sprite cache the compositor pastes from.

Importing this package selects OSMesa (:mod:`synthgen.gl`) before anything imports pyrender.
"""

import synthgen.gl  # noqa: F401
