"""synthgen: synthetic training data for seeing and grasping cylinders and boxes.

Data flows one way: meshes -> render -> composite + labels -> export -> detector -> grasp.
The geometry conventions every stage shares live in :mod:`synthgen.geometry`.
"""

__version__ = "0.1.0"
