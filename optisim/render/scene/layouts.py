"""Seeded object layouts: random clutter in the camera's view, a corridor of pillars.

Each generator is a pure function of its config and a seed, returning named objects;
the same seed gives the same objects, bit for bit.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...config import CameraConfig, require
from ...motion import rotation_about
from .objects import Box, Cylinder, Plane, SceneObject, Sphere
from .texture import TextureConfig

#: Full horizontal and vertical field of view of the default full-size camera, degrees
#: (2 atan(6.22 mm / (2 x 16.5 mm)) = 21.3 across, 12.0 down).
DEFAULT_FIELD_OF_VIEW = tuple(math.degrees(a) for a in CameraConfig.preset("full").field_of_view)
CLUTTER_KINDS = ("box", "cylinder", "sphere", "plane")


def _default_kinds() -> dict[str, float]:
    return {kind: 1.0 for kind in CLUTTER_KINDS}


@dataclasses.dataclass(frozen=True)
class ClutterConfig:
    """Random boxes, cylinders, spheres and slanted planes in the field of view
    (a scene file's ``[clutter]`` table)."""

    seed: int = 0
    """Seed of the arrangement (and of each object's texture)."""
    count: int = 12
    """Number of objects."""
    kinds: dict[str, float] = dataclasses.field(default_factory=_default_kinds)
    """Relative frequency of each kind of object: box, cylinder, sphere, plane."""
    depth_range: tuple[float, float] = (0.3, 3.0)
    """[near, far] depths in metres that every object lies within entirely."""
    field_of_view: tuple[float, float] = DEFAULT_FIELD_OF_VIEW
    """Full horizontal and vertical field of view, degrees, that object centres fall in
    (default: the full-size camera's)."""
    size: tuple[float, float] = (0.1, 0.4)
    """Range of object sizes (bounding-sphere diameter) as a fraction of the field of
    view's width at the object's depth: near objects are small, far ones big."""
    max_tilt: float = 60.0
    """Largest angle, degrees, between a slanted plane's normal and the view axis."""
    texture: TextureConfig = dataclasses.field(default_factory=lambda: TextureConfig(scale=0.1))
    """Texture given to every object, each with its own seed drawn from ``seed``."""

    def __post_init__(self) -> None:
        require(self.count >= 0, "count", f"must be non-negative, got {self.count}")
        require(bool(self.kinds), "kinds", "must name at least one kind")
        for kind, weight in self.kinds.items():
            require(kind in CLUTTER_KINDS, f"kinds.{kind}", f"unknown kind (expected one of: {', '.join(CLUTTER_KINDS)})")
            require(weight >= 0, f"kinds.{kind}", f"must be a non-negative weight, got {weight}")
        require(sum(self.kinds.values()) > 0, "kinds", "weights must not all be zero")
        h, v = self.field_of_view
        require(0 < h < 180 and 0 < v < 180, "field_of_view", f"must be two angles in (0, 180) degrees, got {list(self.field_of_view)}")
        lo, hi = self.size
        require(0 < lo <= hi < 1, "size", f"must be [low, high] fractions with 0 < low <= high < 1, got {list(self.size)}")
        near, far = self.depth_range
        require(0 < near < far, "depth_range", f"must be [near, far] with 0 < near < far, got {list(self.depth_range)}")
        lo_z, hi_z = self.depth_interval(hi)
        require(lo_z < hi_z, "depth_range", f"too shallow for objects of size {hi} (try a smaller size range)")
        require(0 <= self.max_tilt < 90, "max_tilt", f"must be within [0, 90) degrees, got {self.max_tilt}")

    @property
    def tan_half_fov(self) -> tuple[float, float]:
        """tan of half the horizontal and vertical field of view: the visible
        half-width and half-height per metre of depth."""
        h, v = self.field_of_view
        return math.tan(math.radians(h) / 2), math.tan(math.radians(v) / 2)

    def depth_interval(self, size: float) -> tuple[float, float]:
        """Centre depths z at which an object of relative ``size`` (bounding radius
        size * z * tan_half_fov[0]) lies wholly within the depth range."""
        k = size * self.tan_half_fov[0]
        near, far = self.depth_range
        return near / (1 - k), far / (1 + k)


def _tilted(direction: np.ndarray, tilt: float, azimuth: float) -> np.ndarray:
    """``direction`` tipped by ``tilt`` radians towards the azimuth ``azimuth``."""
    perpendicular = np.cross(direction, [1.0, 0.0, 0.0] if abs(direction[0]) < 0.9 else [0.0, 1.0, 0.0])
    axis = rotation_about(direction, azimuth) @ (perpendicular / np.linalg.norm(perpendicular))
    return rotation_about(axis, tilt) @ direction


def generate_clutter(spec: ClutterConfig, seed: int | None = None) -> dict[str, SceneObject]:
    """A random arrangement drawn from ``spec``; ``seed`` (default ``spec.seed``) picks it.

    Each object's whole bounding sphere lies within ``spec.depth_range`` and its centre
    within ``spec.field_of_view``; objects may touch or interpenetrate.

    Returns:
        Objects named ``clutter_00``, ``clutter_01``, ...
    """
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed if seed is None else seed))
    kinds = list(spec.kinds)
    weights = np.array([spec.kinds[k] for k in kinds], dtype=np.float64)
    tan_h, tan_v = spec.tan_half_fov
    objects: dict[str, SceneObject] = {}
    for i in range(spec.count):
        kind = kinds[rng.choice(len(kinds), p=weights / weights.sum())]
        size = rng.uniform(*spec.size)
        z = rng.uniform(*spec.depth_interval(size))
        radius = size * z * tan_h  # bounding-sphere radius
        center = (float(z * tan_h * rng.uniform(-1, 1)), float(z * tan_v * rng.uniform(-1, 1)), float(z))
        texture = dataclasses.replace(spec.texture, seed=int(rng.integers(2**31)))
        name = f"clutter_{i:02d}"
        if kind == "box":
            proportions = rng.uniform(0.4, 1.0, size=3)
            edges = 2 * radius * proportions / np.linalg.norm(proportions)
            rotation = rng.uniform(-45.0, 45.0, size=3)
            objects[name] = Box(center=center, size=tuple(map(float, edges)), rotation=tuple(map(float, rotation)), texture=texture)
        elif kind == "cylinder":
            slenderness = rng.uniform(0.5, 3.0)  # height / diameter
            r = radius / math.hypot(1.0, slenderness)
            axis = _tilted(np.array([0.0, 1.0, 0.0]), math.radians(rng.uniform(0, 30)), rng.uniform(0, 2 * np.pi))
            objects[name] = Cylinder(center=center, radius=float(r), height=float(2 * slenderness * r), axis=tuple(map(float, axis)), texture=texture)
        elif kind == "sphere":
            objects[name] = Sphere(center=center, radius=float(radius), texture=texture)
        else:
            aspect = rng.uniform(0.5, 2.0)  # width / height
            h = 2 * radius / math.hypot(1.0, aspect)
            normal = _tilted(np.array([0.0, 0.0, -1.0]), math.radians(rng.uniform(0, spec.max_tilt)), rng.uniform(0, 2 * np.pi))
            objects[name] = Plane(center=center, normal=tuple(map(float, normal)), size=(float(aspect * h), float(h)),
                                  rotation=float(rng.uniform(-45, 45)), texture=texture)
    return objects


@dataclasses.dataclass(frozen=True)
class CorridorConfig:
    """Two rows of vertical pillars along +z, a flight path between them (a scene
    file's ``[corridor]`` table). The drone flies along the optical axis; with the
    camera's 21 degree field of view it sees the pillars ahead, not those beside it."""

    seed: int = 0
    """Seed of the jitter, radii and textures."""
    count: int = 10
    """Pillars per row."""
    half_width: float = 0.35
    """Rows stand at x = -half_width and x = +half_width, metres."""
    start: float = 1.0
    """Depth z of the first pillar, metres."""
    spacing: float = 0.8
    """Distance between pillars along a row, metres."""
    stagger: bool = True
    """Offset the right row by half a spacing (a slalom rather than gates)."""
    radius: tuple[float, float] = (0.05, 0.1)
    """Range of pillar radii, metres."""
    height: float = 2.5
    """Pillar height, metres, centred on the camera's height."""
    jitter: float = 0.1
    """Largest random offset of a pillar in x and in z, metres."""
    texture: TextureConfig = dataclasses.field(default_factory=lambda: TextureConfig(scale=0.1))
    """Texture of every pillar, each with its own seed drawn from ``seed``."""

    def __post_init__(self) -> None:
        require(self.count >= 0, "count", f"must be non-negative, got {self.count}")
        lo, hi = self.radius
        require(0 < lo <= hi, "radius", f"must be [low, high] with 0 < low <= high, got {list(self.radius)}")
        require(self.height > 0, "height", f"must be positive, got {self.height}")
        require(self.spacing > 0, "spacing", f"must be positive, got {self.spacing}")
        require(self.jitter >= 0, "jitter", f"must be non-negative, got {self.jitter}")
        require(self.half_width - self.jitter - hi > 0, "half_width",
                f"must exceed jitter + largest radius ({self.jitter + hi:g} m) to keep the flight path clear")
        require(self.jitter + hi < self.spacing / 2, "jitter", "jitter + largest radius must stay under half the spacing")


def generate_corridor(spec: CorridorConfig, seed: int | None = None) -> dict[str, SceneObject]:
    """The pillars of ``spec``; ``seed`` (default ``spec.seed``) picks the jitter.

    Returns:
        Cylinders named ``pillar_L00``, ``pillar_R00``, ... (left row x < 0).
    """
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed if seed is None else seed))
    objects: dict[str, SceneObject] = {}
    for i in range(spec.count):
        for row, side in (("L", -1.0), ("R", 1.0)):
            offset = 0.5 if (spec.stagger and side > 0) else 0.0
            jx, jz = rng.uniform(-spec.jitter, spec.jitter, size=2)
            center = (float(side * spec.half_width + jx), 0.0, float(spec.start + (i + offset) * spec.spacing + jz))
            texture = dataclasses.replace(spec.texture, seed=int(rng.integers(2**31)))
            objects[f"pillar_{row}{i:02d}"] = Cylinder(
                center=center, radius=float(rng.uniform(*spec.radius)), height=spec.height, texture=texture
            )
    return objects
