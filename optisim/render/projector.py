"""The infrared dot projector: a seeded pseudo-random dot pattern and its Mitsuba emitter.

A DOE dot projector fans a laser beam into a fixed pseudo-random constellation of
nearly diffraction-limited dots, each a small cone of light. Mitsuba's ``projector``
emitter (a perfect pinhole projecting an irradiance texture) models exactly that: the
pattern below is rasterised into its texture.

Why the defaults:

* ``min_spacing`` 12 mrad between dot centres (Poisson-disk: no two dots closer, a
  blue-noise spread with no repeating structure): a dot's blurred image through the
  9 mm mask is 30 px = 9 mrad across at 1 m and 49 px = 14 mrad at 2.5 m on the
  full-size sensor, so neighbouring mask images stay apart near the camera and
  start to touch at the far end of the range, as in the paper's images. About 400 dots
  fall in the camera's view.
* ``dot_size`` 0.8 mrad: a DOE dot is a fraction of a milliradian; this is 2.7 full-size
  pixels in focus, small against every defocus blur beyond Z_f.
* ``field_of_view`` 45 x 26 degrees: wider than the camera's 21 x 12 so that with a 5 cm
  baseline the camera's whole view is lit from 0.3 m outwards.
* ``brightness`` 1: the radiance of a white Lambertian surface 1 m away inside a dot,
  in the renderer's relative units (a pixel of the open mask in focus there reads 1).

The wavelength (850 nm) is the camera's design wavelength
(:attr:`optisim.config.CameraConfig.wavelength`): rendering is monochrome; the
wavelength enters through diffraction.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ..config import require


@dataclasses.dataclass(frozen=True)
class ProjectorConfig:
    """The dot projector's pattern and emitter."""

    field_of_view: tuple[float, float] = (45.0, 26.0)
    """Horizontal and vertical field of view, degrees."""
    texture_width: int = 2048
    """Width of the irradiance texture in texels (height follows the field of view)."""
    min_spacing: float = 0.012
    """Smallest angle between two dot centres, radians (Poisson-disk spacing)."""
    dot_count: int = 0
    """If > 0, keep only this many dots (a random subset of the Poisson-disk set)."""
    dot_size: float = 0.0008
    """Angular diameter of a dot, radians."""
    brightness: float = 100.0
    """Radiance of a white Lambertian surface 1 m away inside a dot (relative units)."""
    ambient: float = 0.0
    """Radiance of a dim uniform ambient light; 0 = the dark scene of the paper."""
    seed: int = 0
    """Seed of the dot pattern (a physical projector has one fixed pattern)."""

    def __post_init__(self) -> None:
        fx, fy = self.field_of_view
        require(0 < fx < 170 and 0 < fy < 170, "field_of_view", f"must be in (0, 170) degrees, got {self.field_of_view}")
        require(self.texture_width >= 16, "texture_width", f"must be at least 16 texels, got {self.texture_width}")
        require(self.min_spacing > 0, "min_spacing", f"must be positive, got {self.min_spacing}")
        require(self.dot_count >= 0, "dot_count", f"must be >= 0, got {self.dot_count}")
        require(self.dot_size > 0, "dot_size", f"must be positive, got {self.dot_size}")
        require(self.brightness > 0, "brightness", f"must be positive, got {self.brightness}")
        require(self.ambient >= 0, "ambient", f"must be >= 0, got {self.ambient}")

    @property
    def half_extent(self) -> tuple[float, float]:
        """Half-width and half-height of the pattern on the plane at unit distance."""
        fx, fy = self.field_of_view
        return math.tan(math.radians(fx) / 2), math.tan(math.radians(fy) / 2)

    @property
    def texture_size(self) -> tuple[int, int]:
        """(width, height) in texels, square texels."""
        hx, hy = self.half_extent
        return self.texture_width, max(1, round(self.texture_width * hy / hx))


def poisson_disk(width: float, height: float, spacing: float, rng: np.random.Generator, attempts: int = 30) -> np.ndarray:
    """Bridson's Poisson-disk sampling: points in [0, w] x [0, h], none closer than ``spacing``.

    Returns (N, 2) points in the order they were accepted.
    """
    cell = spacing / math.sqrt(2)
    gw, gh = int(math.ceil(width / cell)), int(math.ceil(height / cell))
    grid = -np.ones((gh, gw), dtype=np.int64)
    points: list[tuple[float, float]] = []
    active: list[int] = []

    def fits(x: float, y: float) -> bool:
        if not (0 <= x < width and 0 <= y < height):
            return False
        gx, gy = int(x / cell), int(y / cell)
        for j in range(max(gy - 2, 0), min(gy + 3, gh)):
            for i in range(max(gx - 2, 0), min(gx + 3, gw)):
                k = grid[j, i]
                if k >= 0:
                    px, py = points[k]
                    if (px - x) ** 2 + (py - y) ** 2 < spacing * spacing:
                        return False
        return True

    def add(x: float, y: float) -> None:
        grid[int(y / cell), int(x / cell)] = len(points)
        active.append(len(points))
        points.append((x, y))

    add(rng.uniform(0, width), rng.uniform(0, height))
    while active:
        slot = int(rng.integers(len(active)))
        cx, cy = points[active[slot]]
        radii = spacing * np.sqrt(rng.uniform(1, 4, attempts))  # uniform in the annulus [r, 2r]
        angles = rng.uniform(0, 2 * math.pi, attempts)
        for r, a in zip(radii, angles):
            x, y = cx + r * math.cos(a), cy + r * math.sin(a)
            if fits(x, y):
                add(x, y)
                break
        else:
            active[slot] = active[-1]
            active.pop()
    return np.asarray(points, dtype=np.float64)


@functools.lru_cache(maxsize=8)
def dot_directions(config: ProjectorConfig) -> np.ndarray:
    """(N, 2) dot centres on the projector's unit-distance plane (x right, y down).

    Cached per config (the pattern is fixed, like a physical projector's) and returned
    read-only.
    """
    hx, hy = config.half_extent
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 0x1D07]))
    points = poisson_disk(2 * hx, 2 * hy, config.min_spacing, rng) - np.array([hx, hy])
    if config.dot_count:
        if config.dot_count > len(points):
            raise ValueError(f"dot_count {config.dot_count} exceeds the {len(points)} dots the spacing allows")
        points = points[np.sort(rng.choice(len(points), config.dot_count, replace=False))]
    points.setflags(write=False)
    return points


@functools.lru_cache(maxsize=4)
def dot_texture(config: ProjectorConfig, supersample: int = 4) -> np.ndarray:
    """(H, W) float32 irradiance texture: 1 inside each dot, anti-aliased at its rim
    (cached per config, read-only).

    A texel's value is the fraction of its ``supersample`` x ``supersample`` sub-texel
    centres inside a dot (the largest over overlapping dots). Every dot covers the same
    (2 reach + 1)^2 texels around the texel holding its centre, so all dots are
    rasterised at once, in batches that bound the memory.
    """
    width, height = config.texture_size
    hx, hy = config.half_extent
    texel = 2 * hx / width
    radius = config.dot_size / 2  # the plane is at unit distance: angle ~ length
    texture = np.zeros((height, width), dtype=np.float64)
    reach = int(math.ceil(radius / texel)) + 1
    k = supersample
    side = 2 * reach + 1
    sub = (np.arange(k) + 0.5) / k
    offsets = np.arange(side)
    dots = np.asarray(dot_directions(config), dtype=np.float64)
    centres = (dots + np.array([hx, hy])) / texel  # (N, 2) x, y in texels
    batch = max(1, 2**22 // (side * k) ** 2)
    for start in range(0, len(centres), batch):
        cx, cy = centres[start:start + batch].T
        rows = np.trunc(cy).astype(np.int64)[:, None] - reach + offsets  # (n, side) texel rows and columns
        cols = np.trunc(cx).astype(np.int64)[:, None] - reach + offsets
        dy2 = ((rows[:, :, None] + sub).reshape(len(cy), -1) - cy[:, None]) ** 2  # (n, side k) per sub-row
        dx2 = ((cols[:, :, None] + sub).reshape(len(cx), -1) - cx[:, None]) ** 2
        distance2 = dx2[:, None, :] + dy2[:, :, None]  # (n, side k, side k) sub-texel centres
        distance2 *= texel**2  # texels^2 -> the plane's units
        inside = (distance2 <= radius**2).view(np.uint8).reshape(len(cx), side, k, side, k)
        coverage = inside.sum(axis=(2, 4), dtype=np.int32) / (k * k)
        keep = ((rows >= 0) & (rows < height))[:, :, None] & ((cols >= 0) & (cols < width))[:, None, :]
        r = np.broadcast_to(rows[:, :, None], keep.shape)[keep]
        c = np.broadcast_to(cols[:, None, :], keep.shape)[keep]
        np.maximum.at(texture, (r, c), coverage[keep])
    texture = texture.astype(np.float32)
    texture.setflags(write=False)
    return texture


def texture_tensor(texture: np.ndarray):
    """The (H, W) irradiance texture as the active variant's bitmap data (one channel, or
    three alike for RGB variants)."""
    import mitsuba as mi

    data = np.asarray(texture, dtype=np.float32)[..., None]
    if not mi.variant().endswith("mono"):
        data = np.repeat(data, 3, axis=-1)
    return mi.TensorXf(np.ascontiguousarray(data))


def projector_dict(config: ProjectorConfig, to_world: np.ndarray, texture: np.ndarray | None = None) -> dict:
    """Mitsuba dict of the ``projector`` emitter for a projector-to-world pose (OpenCV frames).

    Build a fresh dict for every ``load_dict``: loading consumes the texture tensor.
    """
    if texture is None:
        texture = dot_texture(config)
    return {
        "type": "projector",
        "irradiance": {
            "type": "bitmap",
            "data": texture_tensor(texture),
            "raw": True,
            "filter_type": "nearest",
        },
        "fov": config.field_of_view[0],
        "fov_axis": "x",
        "scale": config.brightness,
        "to_world": mitsuba_transform(projector_frame(to_world)),
    }


def projector_frame(to_world: np.ndarray) -> np.ndarray:
    """Mitsuba's projector looks along +z with x left and y up; ours has x right, y down."""
    return np.asarray(to_world, dtype=np.float64) @ np.diag([-1.0, -1.0, 1.0, 1.0])


def mitsuba_transform(matrix: np.ndarray):
    import mitsuba as mi

    return mi.ScalarTransform4f(np.asarray(matrix, dtype=np.float64).tolist())


def ambient_dict(config: ProjectorConfig) -> dict | None:
    """A constant environment emitter for the optional ambient term (None when off)."""
    if config.ambient <= 0:
        return None
    return {"type": "constant", "radiance": {"type": "uniform", "value": config.ambient}}
