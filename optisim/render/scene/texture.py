"""Procedural near-infrared albedo textures: rock with moss patches.

Under the 850 nm dot projector an object's texture only modulates how bright each dot
is, so what matters is a realistic spread of near-infrared reflectance: bare rock is
grey and dull (about 0.2-0.35 at 850 nm, with grain and dark cracks) while vegetation
is bright in the near-infrared (the "red edge": moss reflects about 0.4-0.6).

The texture is multi-octave value noise on a periodic lattice, so it tiles seamlessly
(round a cylinder, across a sphere's seam) and its features have a physical size
(``scale``, metres) whatever the image resolution. It is a pure function of its
config, the image size and the physical extent the image spans.

Example:
    >>> spec = TextureConfig(seed=3, moss_fraction=0.25)
    >>> img = texture_image(spec, 128)
    >>> img.shape, img.dtype, bool(0.2 <= img.min() and img.max() <= 0.6)
    ((128, 128), dtype('float32'), True)
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from ...config import require

#: Texels per feature size: the finest octave (grain, scale / 16) gets two texels.
TEXELS_PER_FEATURE = 32
#: Largest texture side the scene conversion generates, texels.
MAX_TEXTURE_SIZE = 2048


def _albedo_range(value: tuple[float, float], key: str) -> None:
    lo, hi = value
    require(0 <= lo <= hi <= 1, key, f"must be [low, high] reflectances with 0 <= low <= high <= 1, got {list(value)}")


@dataclasses.dataclass(frozen=True)
class TextureConfig:
    """A procedural albedo texture (``[objects.NAME.texture]``)."""

    kind: Literal["rock_moss"] = "rock_moss"
    """The texture family; "rock_moss" is grey rock with near-infrared-bright moss."""
    seed: int = 0
    """Seed of the noise: the same seed gives the same texture."""
    scale: float = 0.15
    """Size of the largest features (rock mottling, moss patches), metres."""
    rock_albedo: tuple[float, float] = (0.2, 0.35)
    """Reflectance range of bare rock at 850 nm, [low, high]."""
    moss_albedo: tuple[float, float] = (0.4, 0.6)
    """Reflectance range of moss at 850 nm, [low, high]."""
    moss_fraction: float = 0.3
    """Fraction of the surface covered by moss, 0 to 1."""

    def __post_init__(self) -> None:
        require(self.scale > 0, "scale", f"must be a positive size in metres, got {self.scale}")
        _albedo_range(self.rock_albedo, "rock_albedo")
        _albedo_range(self.moss_albedo, "moss_albedo")
        require(0 <= self.moss_fraction <= 1, "moss_fraction", f"must be within [0, 1], got {self.moss_fraction}")

    @property
    def albedo_range(self) -> tuple[float, float]:
        """The smallest and largest reflectance the texture can take."""
        return min(self.rock_albedo[0], self.moss_albedo[0]), max(self.rock_albedo[1], self.moss_albedo[1])


def texture_shape(spec: TextureConfig, extent: tuple[float, float]) -> tuple[int, int]:
    """Image (height, width) that resolves ``spec``'s finest features over ``extent``
    (width, height) metres, capped at :data:`MAX_TEXTURE_SIZE`."""
    def side(length: float) -> int:
        return int(np.clip(np.ceil(length / spec.scale * TEXELS_PER_FEATURE), 16, MAX_TEXTURE_SIZE))

    return side(extent[1]), side(extent[0])


def _fade(t: np.ndarray) -> np.ndarray:
    """Quintic smoothstep: C2-continuous interpolation between lattice values."""
    return t * t * t * (t * (t * 6 - 15) + 10)


def _value_noise(rng: np.random.Generator, cells: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """Periodic value noise in [0, 1]: random lattice values (cells high x wide), smoothly
    interpolated onto an image of ``shape``; the lattice wraps at the image edges."""
    lattice = rng.random(cells)
    rows = _interpolate(lattice, shape[0], axis=0)
    return _interpolate(rows, shape[1], axis=1)


def _interpolate(lattice: np.ndarray, size: int, axis: int) -> np.ndarray:
    n = lattice.shape[axis]
    u = (np.arange(size) + 0.5) / size * n
    i0 = np.floor(u).astype(np.int64)
    w = _fade(u - i0)
    a, b = np.take(lattice, i0 % n, axis=axis), np.take(lattice, (i0 + 1) % n, axis=axis)
    w = w[:, None] if axis == 0 else w[None, :]
    return a + (b - a) * w


def _fbm(seed: np.random.SeedSequence, cells: tuple[int, int], shape: tuple[int, int], octaves: int) -> np.ndarray:
    """Fractal sum of ``octaves`` value-noise layers, each twice as fine and half as
    strong as the last, normalised to [0, 1]."""
    rng = np.random.default_rng(seed)
    total = np.zeros(shape)
    for k in range(octaves):
        total += 0.5**k * _value_noise(rng, (cells[0] << k, cells[1] << k), shape)
    return total / (2 - 0.5 ** (octaves - 1))


def _smoothstep(lo: float, hi: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _contrast(x: np.ndarray, gain: float) -> np.ndarray:
    """Stretch fractal noise (which clusters round 0.5) back over [0, 1]."""
    return np.clip((x - 0.5) * gain + 0.5, 0.0, 1.0)


def texture_image(
    spec: TextureConfig, resolution: int | tuple[int, int], extent: tuple[float, float] = (1.0, 1.0)
) -> np.ndarray:
    """Render ``spec`` as an albedo image.

    Args:
        spec: the texture.
        resolution: image size, an int for a square or (height, width).
        extent: (width, height) in metres that the image spans: sets how many features
            fit across. The lattice has a whole number of cells across each way, so
            the image tiles seamlessly.

    Returns:
        (height, width) float32 reflectances within ``spec.albedo_range``.
    """
    shape = (resolution, resolution) if isinstance(resolution, int) else tuple(resolution)
    require(len(shape) == 2 and min(shape) > 0, "resolution", f"must be positive, got {resolution}")
    cells = tuple(max(1, round(length / spec.scale)) for length in (extent[1], extent[0]))
    base, grain, crack, moss, moss_detail = np.random.SeedSequence(spec.seed).spawn(5)

    def fine(factor: int) -> tuple[int, int]:
        return cells[0] * factor, cells[1] * factor

    # Rock: mottled grey, fine grain, and dark cracks along an iso-line of a noise field.
    tone = 0.75 * _contrast(_fbm(base, cells, shape, 4), 2.5) + 0.25 * _value_noise(np.random.default_rng(grain), fine(16), shape)
    ridge = np.abs(_fbm(crack, fine(2), shape, 3) - 0.5)
    tone *= 1.0 - 0.8 * (1.0 - _smoothstep(0.0, 0.02, ridge))
    lo, hi = spec.rock_albedo
    rock = lo + (hi - lo) * tone

    # Moss: patches where a low-frequency field is in its top moss_fraction, soft-edged.
    if spec.moss_fraction <= 0:
        cover = np.zeros(shape)
    elif spec.moss_fraction >= 1:
        cover = np.ones(shape)
    else:
        field = _fbm(moss, cells, shape, 4)
        threshold = np.quantile(field, 1.0 - spec.moss_fraction)
        cover = _smoothstep(threshold - 0.015, threshold + 0.015, field)
    lo, hi = spec.moss_albedo
    moss_albedo = lo + (hi - lo) * _contrast(_fbm(moss_detail, fine(4), shape, 3), 2.5)
    return ((1.0 - cover) * rock + cover * moss_albedo).astype(np.float32)
