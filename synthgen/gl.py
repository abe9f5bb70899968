"""Headless OpenGL: select OSMesa before PyOpenGL is first imported.

Import this module (or :mod:`synthgen.render`) before ``pyrender`` anywhere in the project.
An existing ``PYOPENGL_PLATFORM`` (e.g. ``egl`` on a GPU machine) is respected.
"""

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
