"""Viewpoints spread uniformly over the part of the view sphere above the table.

A viewpoint looks at a target (the object's centre) from ``elevation`` above the support plane and
``azimuth`` around the vertical, at ``distance``, with the camera turned by ``roll`` about its optical
axis. Uniform over the sphere means uniform in ``sin(elevation)`` (Archimedes' hat-box theorem: the
area of a spherical zone is proportional to its height), so the cap between elevations ``e0`` and
``e1`` is covered by a Fibonacci spiral whose heights ``sin(e)`` are evenly spaced and whose azimuths
advance by the golden angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from synthgen.errors import UserError

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
#: The default roll range, +-degrees: a camera held or mounted upright, so the table's up stays near the
#: image's up. That is what tells a box's top from its sides and a standing can's top from a lying can's
#: cap; at any roll the two look alike, and a detector trained so finds fewer tops in upright frames
#: (bench/ABLATION.md, "An upright camera").
UPRIGHT_ROLL_DEG = 30.0
DEFAULT_ROLL = f"{-UPRIGHT_ROLL_DEG:g}:{UPRIGHT_ROLL_DEG:g}"  # ``--roll``'s default


@dataclass(frozen=True)
class Viewpoint:
    """Where the camera is relative to its target: radians and metres."""

    elevation: float
    azimuth: float
    distance: float
    roll: float = 0.0

    def T_world_cam(self, target_world=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The camera pose (OpenCV frame) looking at ``target_world`` from this viewpoint.

        With zero roll the image x axis stays horizontal (world z has no x component), so the pose is
        defined at every elevation including straight down; ``roll`` then turns the camera about its
        optical axis (positive: the image content turns counter-clockwise on screen).
        """
        ce, se = math.cos(self.elevation), math.sin(self.elevation)
        ca, sa = math.cos(self.azimuth), math.sin(self.azimuth)
        back = np.array([ce * ca, ce * sa, se])  # from the target toward the camera
        z_cam = -back
        x_cam = np.array([-sa, ca, 0.0])
        y_cam = np.cross(z_cam, x_cam)
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        R_world_cam = np.column_stack([x_cam, y_cam, z_cam]) @ np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = R_world_cam
        T[:3, 3] = np.asarray(target_world, dtype=float) + self.distance * back
        return T

    def to_json(self) -> dict:
        return {"elevation": self.elevation, "azimuth": self.azimuth, "distance": self.distance, "roll": self.roll}


def parse_range(text: str, what: str, lo: float, hi: float) -> tuple[float, float]:
    """``"MIN:MAX"`` (or one number) -> ``(min, max)``, checked to lie in ``[lo, hi]``; UserError otherwise."""
    parts = str(text).split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or any(math.isnan(v) for v in values):
        raise UserError(f"{what} {text!r} is not MIN:MAX (two numbers separated by a colon, e.g. 30:90)")
    a, b = values[0], values[-1]
    if a > b:
        raise UserError(f"{what} {text!r}: MIN {a:g} is larger than MAX {b:g}; swap them")
    if a < lo or b > hi:
        raise UserError(f"{what} {text!r} is out of range: both ends must lie in [{lo:g}, {hi:g}]")
    return a, b


@dataclass(frozen=True)
class ViewSpec:
    """The sampled region: elevation and roll ranges (radians), distance range (metres)."""

    elevation: tuple[float, float] = (math.radians(30.0), math.radians(90.0))
    distance: tuple[float, float] = (0.4, 1.2)
    roll: tuple[float, float] = (-math.radians(UPRIGHT_ROLL_DEG), math.radians(UPRIGHT_ROLL_DEG))

    def __post_init__(self):
        (e0, e1), (d0, d1) = self.elevation, self.distance
        if not (0.0 <= e0 <= e1 <= math.pi / 2 + 1e-12):
            raise UserError(f"elevation {math.degrees(e0):g}:{math.degrees(e1):g} deg must satisfy "
                            "0 <= MIN <= MAX <= 90 (degrees above the table)")
        if not (0.0 < d0 <= d1):
            raise UserError(f"distance {d0:g}:{d1:g} m must satisfy 0 < MIN <= MAX")
        if self.roll[0] > self.roll[1]:
            raise UserError(f"roll {self.roll}: MIN is larger than MAX")

    @classmethod
    def parse(cls, elevation: str = "20:90", distance: str = "0.4:1.2", roll: str = DEFAULT_ROLL) -> "ViewSpec":
        """From CLI strings: elevation and roll in degrees, distance in metres."""
        e0, e1 = parse_range(elevation, "--elevation", 0.0, 90.0)
        d0, d1 = parse_range(distance, "--distance", 1e-3, 1e3)
        r0, r1 = parse_range(roll, "--roll", -180.0, 180.0)
        return cls((math.radians(e0), math.radians(e1)), (d0, d1), (math.radians(r0), math.radians(r1)))

    def to_json(self) -> dict:
        return {"elevation": list(self.elevation), "distance": list(self.distance), "roll": list(self.roll)}


def _elevation_from_height(spec: ViewSpec, t: np.ndarray) -> np.ndarray:
    """Elevations at fractions ``t`` in [0, 1] of the cap's height ``sin(e)`` (uniform in area)."""
    z0, z1 = math.sin(spec.elevation[0]), math.sin(spec.elevation[1])
    return np.arcsin(np.clip(z0 + t * (z1 - z0), -1.0, 1.0))


def fibonacci_viewpoints(n: int, spec: ViewSpec, rng: np.random.Generator) -> list[Viewpoint]:
    """``n`` viewpoints covering the cap evenly: a Fibonacci spiral with a random azimuth offset.

    Distances are stratified (one per ``1/n`` slice of the range, in random order) and rolls uniform,
    all drawn from ``rng``; the same ``rng`` state gives the same list.
    """
    if n < 1:
        raise UserError(f"number of viewpoints must be at least 1, got {n}")
    i = np.arange(n)
    elevation = _elevation_from_height(spec, (i + 0.5) / n)
    azimuth = np.mod(rng.uniform(0.0, 2 * math.pi) + GOLDEN_ANGLE * i, 2 * math.pi)
    d0, d1 = spec.distance
    distance = d0 + (rng.permutation(n) + rng.uniform(size=n)) / n * (d1 - d0)
    roll = rng.uniform(spec.roll[0], spec.roll[1], size=n)
    return [Viewpoint(float(e), float(a), float(d), float(r))
            for e, a, d, r in zip(elevation, azimuth, distance, roll)]


def sample_viewpoint(spec: ViewSpec, rng: np.random.Generator) -> Viewpoint:
    """One viewpoint drawn uniformly (by area) from the cap, distance and roll uniform in their ranges."""
    elevation = float(_elevation_from_height(spec, np.array(rng.uniform())))
    return Viewpoint(elevation, float(rng.uniform(0.0, 2 * math.pi)),
                     float(rng.uniform(*spec.distance)), float(rng.uniform(*spec.roll)))
