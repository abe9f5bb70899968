"""One plain record of "what is where": camera, objects, lights.

The pyrender back-end renders a :class:`Scene`, the label projector projects the faces of its objects
through the same camera, and the pybullet cell simulates the same poses -- so a label, a pixel and a
grasp cannot disagree about where an object is (the lesson of Kubric's scene, without its machinery).

Frames follow :mod:`synthgen.geometry`: world +z up with the table at z = 0, OpenCV camera frame
(+x right, +y down, +z forward), ``T_a_b`` maps frame-b points to frame a.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


def _frozen_array(a, shape: tuple[int, ...]) -> np.ndarray:
    out = np.array(a, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class Camera:
    """A distortion-free pinhole camera: intrinsics ``K`` for a ``width`` x ``height`` image and its pose."""

    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        object.__setattr__(self, "K", _frozen_array(self.K, (3, 3)))
        object.__setattr__(self, "T_world_cam", _frozen_array(self.T_world_cam, (4, 4)))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def T_cam_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_cam)

    @property
    def position_world(self) -> np.ndarray:
        return self.T_world_cam[:3, 3].copy()

    def posed(self, T_world_cam: np.ndarray) -> "Camera":
        """The same intrinsics at another pose."""
        return dataclasses.replace(self, T_world_cam=T_world_cam)

    def window(self, x0: int, y0: int, width: int, height: int) -> "Camera":
        """The camera whose image is the window ``[x0, x0+width) x [y0, y0+height)`` of this one's.

        Pixel ``(u, v)`` of the window is pixel ``(u + x0, v + y0)`` of the full image (a principal-point
        shift), so rendering a window renders exactly those pixels of the full frame.
        """
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return Camera(K, width, height, self.T_world_cam)

    def supersampled(self, factor: int) -> "Camera":
        """The camera of an image ``factor`` times finer whose ``factor x factor`` pixel blocks tile ours.

        Our pixel ``(u, v)`` covers ``[u - 1/2, u + 1/2]``; fine pixel ``factor * u + j`` has its centre at
        ``u + (j + 1/2) / factor - 1/2``, hence ``u_fine = factor * u + (factor - 1) / 2``.
        """
        s = int(factor)
        K = self.K.copy()
        K[:2, :] *= s
        K[0, 2] += (s - 1) / 2.0
        K[1, 2] += (s - 1) / 2.0
        return Camera(K, self.width * s, self.height * s, self.T_world_cam)

    def to_json(self) -> dict:
        return {"K": self.K.tolist(), "width": self.width, "height": self.height,
                "T_world_cam": self.T_world_cam.tolist()}


@dataclass(frozen=True)
class Appearance:
    """How an object's material is varied: identity (the mesh as scanned) unless jittered.

    ``hue_shift`` rotates the hue of the object's rendered colours (radians); ``gloss`` in [0, 1] sets the
    material's smoothness (None keeps the mesh's); ``texture_seed`` draws a procedural texture for a
    mesh whose texture is missing (None keeps it plain), and for any mesh when ``retextured`` (texture
    randomisation: the shape under a random texture, so a detector learns tops, not packages).
    ``face_gloss`` sets the smoothness of the mesh where it lies on the primitive's labelled faces -- a can's metal lids, a carton's laminated faces --
    apart from the rest (None: as the rest); ``sag_m`` and ``squeeze`` dent a box's upward face
    (:func:`synthgen.render.dents.dent_face`; the labels are unchanged).
    """

    hue_shift: float = 0.0
    gloss: float | None = None
    texture_seed: int | None = None
    retextured: bool = False
    face_gloss: float | None = None
    sag_m: float = 0.0
    squeeze: float = 0.0

    @property
    def is_fixed(self) -> bool:
        return self == Appearance()

    @property
    def dented(self) -> bool:
        return self.sag_m > 0.0 or self.squeeze > 0.0

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class ObjectPose:
    """An object (by name) placed in the world: ``T_world_obj`` maps its mesh frame to the world.

    ``labelled`` objects are library objects whose faces are labelled; the others (distractors) are
    rendered, simulated and occlude, but carry no labels.
    """

    name: str
    T_world_obj: np.ndarray
    appearance: Appearance = Appearance()
    labelled: bool = True

    def __post_init__(self):
        object.__setattr__(self, "T_world_obj", _frozen_array(self.T_world_obj, (4, 4)))


@dataclass(frozen=True)
class Light:
    """A directional light: it shines *along* ``direction_world`` (unit), with linear RGB colour and intensity."""

    direction_world: tuple[float, float, float]
    colour_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 3.0

    def __post_init__(self):
        d = np.asarray(self.direction_world, dtype=float)
        object.__setattr__(self, "direction_world", tuple(float(x) for x in d / np.linalg.norm(d)))
        object.__setattr__(self, "colour_rgb", tuple(float(x) for x in self.colour_rgb))
        object.__setattr__(self, "intensity", float(self.intensity))

    def to_json(self) -> dict:
        return {"direction_world": list(self.direction_world), "colour_rgb": list(self.colour_rgb),
                "intensity": self.intensity}


@dataclass(frozen=True)
class Lighting:
    """The lights of a scene: directional lights plus an ambient term (linear RGB)."""

    lights: tuple[Light, ...]
    ambient_rgb: tuple[float, float, float] = (0.25, 0.25, 0.25)

    def __post_init__(self):
        # Floats always: pyrender reads integer colours as 0..255.
        object.__setattr__(self, "lights", tuple(self.lights))
        object.__setattr__(self, "ambient_rgb", tuple(float(x) for x in self.ambient_rgb))

    def to_json(self) -> dict:
        return {"lights": [light.to_json() for light in self.lights], "ambient_rgb": list(self.ambient_rgb)}


@dataclass(frozen=True, eq=False)
class Scene:
    """What is where: one camera, the posed objects (several may share a library name) and the lighting.

    The table, where there is one, is the world plane z = 0.
    """

    camera: Camera
    objects: tuple[ObjectPose, ...]
    lighting: Lighting

    def to_json(self) -> dict:
        return {"camera": self.camera.to_json(), "lighting": self.lighting.to_json(),
                "objects": [{"name": o.name, "T_world_obj": o.T_world_obj.tolist(), "labelled": o.labelled,
                             "appearance": o.appearance.to_json()} for o in self.objects]}
