"""Scene objects: the ``[objects.NAME]`` tables of a scene file and their geometry.

World coordinates are the rig's rest pose (OpenCV: x right, y down, z forward, metres;
the lens centre at the origin looking along +z), see :mod:`optisim.motion`.

Every object but a mesh is placed either by ``center`` or by ``distance``: the depth
at which the optical axis (the ray from the lens centre along +z) first meets the
object, with the object centred on that axis. So the paper's "box at distance d" is
``distance = d``: its front face is at z = d, however the box is sized or turned.

Each object has a diffuse near-infrared material: a constant ``albedo`` or a
procedural ``texture`` table.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...config import build, pop_tag, require
from ...errors import ConfigError
from ...motion import Pose, rotation_about, rotation_from_euler
from .texture import TextureConfig

Vec3 = tuple[float, float, float]
#: Albedo of an object that gives neither ``albedo`` nor ``texture``.
DEFAULT_ALBEDO = 0.5
#: Metres per unit of a mesh file.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
OPTICAL_AXIS = np.array([0.0, 0.0, 1.0])


def frame_from_normal(normal: Vec3 | np.ndarray, spin: float = 0.0) -> np.ndarray:
    """Rotation whose local z is ``normal`` and local y is as close to world y (down)
    as it can be, then turned by ``spin`` degrees about the normal.

    A plane facing the camera (normal -z) gets its width along world x and its height
    along world y; a vertical cylinder (axis y) is turned the same way."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    reference = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.999 else np.array([0.0, 0.0, 1.0])
    y = reference - reference.dot(n) * n
    y /= np.linalg.norm(y)
    frame = np.column_stack([np.cross(y, n), y, n])
    return frame @ rotation_about([0.0, 0.0, 1.0], np.radians(spin))


def _positive(values: float | tuple[float, ...], key: str) -> None:
    seq = values if isinstance(values, tuple) else (values,)
    require(all(v > 0 for v in seq), key, f"must be positive, got {list(seq) if len(seq) > 1 else seq[0]}")


@dataclasses.dataclass(frozen=True)
class SceneObject:
    """What every object has: its material."""

    type: str = dataclasses.field(default="", init=False)
    """The object's kind (the table's ``type`` key)."""
    albedo: float | None = None
    """Constant diffuse reflectance at 850 nm, 0 to 1 (0.5 if there is no texture)."""
    texture: TextureConfig | None = None
    """A procedural reflectance texture instead of a constant ``albedo``."""

    def __post_init__(self) -> None:
        if self.albedo is not None:
            require(0 <= self.albedo <= 1, "albedo", f"must be a reflectance within [0, 1], got {self.albedo}")
            require(self.texture is None, "albedo", "give either albedo or texture, not both")

    @property
    def reflectance(self) -> float:
        """The constant albedo (meaningless when a texture is set)."""
        return DEFAULT_ALBEDO if self.albedo is None else self.albedo

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min corner, max corner) in world coordinates."""
        raise NotImplementedError

    def texture_extent(self) -> tuple[float, float]:
        """(width, height) in metres that the shape's texture coordinates [0, 1]^2 span."""
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class PlacedObject(SceneObject):
    """An object placed by ``center`` or by ``distance`` along the optical axis."""

    center: Vec3 | None = None
    """Centre in world coordinates, metres."""
    distance: float | None = None
    """Depth at which the optical axis first meets the object, metres; the object is
    then centred on the axis. Give this or ``center``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.center is None or self.distance is None, "distance", "give either center or distance, not both")
        require(self.center is not None or self.distance is not None, "center",
                "missing: give center = [x, y, z] or distance = depth on the optical axis")
        if self.distance is not None:
            _positive(self.distance, "distance")

    @property
    def orientation(self) -> np.ndarray:
        """Object-to-world rotation matrix."""
        return np.eye(3)

    @property
    def position(self) -> np.ndarray:
        """The object's centre in world coordinates, metres."""
        if self.center is not None:
            return np.array(self.center, dtype=np.float64)
        along_axis = self.orientation.T @ OPTICAL_AXIS  # the optical axis in object coordinates
        return np.array([0.0, 0.0, self.distance + self._reach(along_axis)])

    @property
    def pose(self) -> Pose:
        """Object-to-world transform (rotation and centre; sizes are separate)."""
        return Pose(self.orientation, self.position)

    def _reach(self, direction: np.ndarray) -> float:
        """Distance from the centre to the surface along unit ``direction`` (object
        coordinates): how far behind its front the centre of a convex object lies."""
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class Plane(PlacedObject):
    """A flat rectangle (a wall, a slanted board). Mitsuba: ``rectangle``."""

    type: str = dataclasses.field(default="plane", init=False)
    normal: Vec3 = (0.0, 0.0, -1.0)
    """Normal (any length); the default faces the camera."""
    size: tuple[float, float] = (1.0, 1.0)
    """Width and height, metres (width along world x when the plane faces the camera)."""
    rotation: float = 0.0
    """In-plane rotation about the normal, degrees."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(any(self.normal), "normal", "must not be the zero vector")
        _positive(self.size, "size")
        if self.distance is not None:
            n = np.asarray(self.normal) / np.linalg.norm(self.normal)
            require(abs(n[2]) > 1e-6, "normal", "a plane placed by distance must cross the optical axis (normal with a z part)")

    @property
    def orientation(self) -> np.ndarray:
        return frame_from_normal(self.normal, self.rotation)

    def _reach(self, direction: np.ndarray) -> float:
        return 0.0  # the optical axis crosses the plane at its centre

    def corners(self) -> np.ndarray:
        """The four corners in world coordinates (4, 3)."""
        w, h = self.size
        local = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]]) / 2
        return self.pose.apply(local)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        corners = self.corners()
        return corners.min(axis=0), corners.max(axis=0)

    def texture_extent(self) -> tuple[float, float]:
        return self.size


@dataclasses.dataclass(frozen=True)
class Box(PlacedObject):
    """A rectangular box (the paper's obstacle). Mitsuba: ``cube``."""

    type: str = dataclasses.field(default="box", init=False)
    size: Vec3 = (1.0, 1.0, 1.0)
    """Width (x), height (y) and depth (z) before rotation, metres."""
    rotation: Vec3 = (0.0, 0.0, 0.0)
    """Euler angles in degrees about the fixed x, y, z axes, applied in that order."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(self.size, "size")

    @property
    def orientation(self) -> np.ndarray:
        return rotation_from_euler(self.rotation)

    def _reach(self, direction: np.ndarray) -> float:
        half = np.asarray(self.size) / 2
        with np.errstate(divide="ignore"):
            return float(np.min(half / np.abs(direction)))  # first slab the ray leaves by

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        half = np.abs(self.orientation) @ (np.asarray(self.size) / 2)
        return self.position - half, self.position + half

    def texture_extent(self) -> tuple[float, float]:
        side = max(self.size)  # every face maps the whole texture
        return side, side


@dataclasses.dataclass(frozen=True)
class Cylinder(PlacedObject):
    """A closed cylinder (a pillar, a tree trunk). Mitsuba: ``cylinder`` plus two
    ``disk`` caps."""

    type: str = dataclasses.field(default="cylinder", init=False)
    radius: float = 0.1
    """Radius, metres."""
    height: float = 1.0
    """Length along the axis, metres."""
    axis: Vec3 = (0.0, 1.0, 0.0)
    """Axis direction (any length); the default, y, is vertical."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(self.radius, "radius")
        _positive(self.height, "height")
        require(any(self.axis), "axis", "must not be the zero vector")

    @property
    def orientation(self) -> np.ndarray:
        return frame_from_normal(self.axis)  # local z along the axis

    @property
    def unit_axis(self) -> np.ndarray:
        return np.asarray(self.axis, dtype=np.float64) / np.linalg.norm(self.axis)

    def _reach(self, direction: np.ndarray) -> float:
        along = abs(direction[2])
        across = np.hypot(direction[0], direction[1])
        side = self.radius / across if across > 0 else np.inf
        cap = self.height / 2 / along if along > 0 else np.inf
        return float(min(side, cap))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.unit_axis
        half = np.abs(a) * self.height / 2 + self.radius * np.sqrt(np.clip(1 - a * a, 0, 1))
        return self.position - half, self.position + half

    def texture_extent(self) -> tuple[float, float]:
        return 2 * np.pi * self.radius, self.height


@dataclasses.dataclass(frozen=True)
class Sphere(PlacedObject):
    """A sphere (a boulder). Mitsuba: ``sphere``."""

    type: str = dataclasses.field(default="sphere", init=False)
    radius: float = 0.1
    """Radius, metres."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive(self.radius, "radius")

    def _reach(self, direction: np.ndarray) -> float:
        return self.radius

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.position - self.radius, self.position + self.radius

    def texture_extent(self) -> tuple[float, float]:
        return 2 * np.pi * self.radius, np.pi * self.radius


@dataclasses.dataclass(frozen=True)
class Mesh(SceneObject):
    """A triangle mesh from an OBJ, PLY, STL (or any format trimesh reads) file.

    The file's vertices are scaled (``units`` x ``scale``), rotated, then translated:
    ``p_world = R (s p_file) + translate``. Faces are shaded flat; the file's texture
    coordinates are used if it has them, else the texture is projected onto the two
    widest sides of the mesh's bounding box.
    """

    type: str = dataclasses.field(default="mesh", init=False)
    file: Path = Path()
    """The mesh file; relative paths are relative to the scene file."""
    translate: Vec3 = (0.0, 0.0, 0.0)
    """Translation applied last, metres."""
    rotate: Vec3 = (0.0, 0.0, 0.0)
    """Euler angles in degrees about the fixed x, y, z axes, applied in that order."""
    scale: float = 1.0
    """Uniform scale factor applied to the file's coordinates (after ``units``)."""
    units: Literal["m", "cm", "mm"] = "m"
    """Length unit of the file's coordinates."""

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.file != Path(), "file", "missing: the mesh file to load")
        require(self.file.is_file(), "file", f"no such file: {self.file}")
        _positive(self.scale, "scale")
        self._read()  # a broken file is reported when the scene loads, not when it renders

    def _read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        return _read_mesh(self.file.resolve(), self.file.stat().st_mtime_ns)

    @property
    def pose(self) -> Pose:
        """Rotation and translation (the scale is separate)."""
        return Pose(rotation_from_euler(self.rotate), self.translate)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-space vertices (N, 3) float64, faces (M, 3) int64 and texture
        coordinates (N, 2) float64."""
        vertices, faces, uv = self._read()
        world = self.pose.apply(vertices * (UNITS[self.units] * self.scale))
        if uv is None:
            uv = _projected_uv(world)
        return world, faces, uv

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        world = self.arrays()[0]
        return world.min(axis=0), world.max(axis=0)

    def texture_extent(self) -> tuple[float, float]:
        lo, hi = self.bounds()
        extent = np.sort(hi - lo)[::-1]
        return float(max(extent[0], 1e-6)), float(max(extent[1], 1e-6))


@functools.lru_cache(maxsize=16)
def _read_mesh(path: Path, mtime_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Vertices, faces and (if the file has them) texture coordinates, cached per file version."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for unreadable files
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ConfigError(f"file: cannot read the mesh {path} ({reason})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"file: {path} holds no triangles")
    uv = getattr(mesh.visual, "uv", None)
    uv = None if uv is None or len(uv) != len(mesh.vertices) else np.asarray(uv, dtype=np.float64)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    for array in (vertices, faces, uv):
        if array is not None:
            array.flags.writeable = False
    return vertices, faces, uv


def _projected_uv(vertices: np.ndarray) -> np.ndarray:
    """Texture coordinates by projecting onto the two widest bounding-box axes."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    u_axis, v_axis = np.argsort(hi - lo)[::-1][:2]
    span = np.maximum(hi - lo, 1e-12)
    return np.column_stack([(vertices[:, u_axis] - lo[u_axis]) / span[u_axis], (vertices[:, v_axis] - lo[v_axis]) / span[v_axis]])


OBJECT_TYPES: dict[str, type[SceneObject]] = {
    "plane": Plane,
    "box": Box,
    "cylinder": Cylinder,
    "sphere": Sphere,
    "mesh": Mesh,
}


def object_from_dict(data: Any, where: str, base_dir: Path | None = None) -> SceneObject:
    """Build an object from its table, choosing the class by its ``type`` key.

    Args:
        data: the ``[objects.NAME]`` table.
        where: dotted prefix for errors, e.g. ``"objects.box."``.
        base_dir: folder that relative mesh paths are relative to.
    """
    cls, table = pop_tag(data, "type", OBJECT_TYPES, where, "object")
    if cls is Mesh and isinstance(table.get("file"), str) and base_dir is not None:
        table["file"] = str(base_dir / table["file"])
    return build(cls, table, where)
