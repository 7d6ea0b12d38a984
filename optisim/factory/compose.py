"""Composed samples: random depth layouts imaged from the event-frame bank, with occlusion.

A layout is a stack of layers, back to front: shapes (random polygons, ellipses,
slanted rectangles) at random depths on a blank background (no return, depth 0, as in
the paper) or, sometimes, a wall. The ground truth is the front-most layer at each pixel.

Each layer is imaged as occlusion forms an image, from the back to the front:

- its dots are the bank's event frame at one bank depth, shifted by a whole number of
  pixels for the projector's parallax between that depth and the layer's (the dots
  slide by f_px * baseline * (1/Z - 1/Z_k)); a slanted layer takes, region by region,
  one of the two bank depths around it at random (weighted in 1/Z), never a blend, so
  counts stay whole and keep the rendered frames' grain;
- its coverage is its mask blurred by its own PSF: the front object's dots spill across
  its silhouette by up to s/2, and it hides what lies behind where it covers the pupil;
  a pixel shows the layer with the probability of that coverage;
- the projector's shadows: a ray that reaches a layer at pixel p would have met a
  nearer layer at p + f_px * baseline * (1/Z_front - 1/Z_back); where it does, p keeps
  its depth but gets no dots (a band f_px * b * (1/Z1 - 1/Z2) wide beside each edge).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.signal import fftconvolve
from skimage.draw import ellipse as draw_ellipse
from skimage.draw import polygon as draw_polygon

from .bank import Bank
from .recipe import AugmentConfig, LayoutConfig, Recipe


@dataclasses.dataclass(frozen=True)
class Layer:
    """One surface of a layout."""

    mask: np.ndarray
    """(H, W) bool: where the surface is."""
    depth: np.ndarray
    """(H, W) float64 depth, metres, of the surface's plane at every pixel (also off the
    mask: its dots blur across the silhouette, and nearer planes cast shadows)."""

    @property
    def key_depth(self) -> float:
        """The depth that orders layers back to front (objects do not interpenetrate)."""
        return float(np.median(self.depth[self.mask]))


def shape_depth(rng: np.random.Generator, cfg: LayoutConfig) -> float:
    """A shape's depth drawn from the layout's ``depth_prior``."""
    if cfg.depth_prior == "inverse":
        return 1.0 / rng.uniform(1.0 / cfg.depth_max, 1.0 / cfg.depth_min)
    return rng.uniform(cfg.depth_min, cfg.depth_max)


def draw_layers(rng: np.random.Generator, height: int, width: int, cfg: LayoutConfig) -> list[Layer]:
    """A random layout as layers ordered back to front (empty ones dropped)."""
    yy, xx = np.mgrid[0:height, 0:width]
    layers: list[Layer] = []

    def plane(depth: float) -> np.ndarray:
        """A depth ramp through ``depth`` at a random point, up to slant_max per width."""
        gx, gy = rng.uniform(-1, 1, 2) * cfg.slant_max / width
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        return depth + gx * (xx - cx) + gy * (yy - cy)

    def place(mask: np.ndarray, depth: np.ndarray | float) -> None:
        if mask.any():
            depth = np.clip(np.broadcast_to(depth, mask.shape), cfg.depth_min, cfg.depth_max).astype(np.float64)
            layers.append(Layer(mask, depth))

    if rng.uniform() < cfg.background_wall:
        # a wall at any depth of the range: were walls only far, a surface filling the
        # view would read as far whatever its blur
        place(np.ones((height, width), bool), plane(rng.uniform(cfg.depth_min, cfg.depth_max)))
    kinds = np.array([cfg.polygon, cfg.ellipse, cfg.slanted])
    for _ in range(int(rng.integers(cfg.shapes_min, cfg.shapes_max + 1))):
        kind = rng.choice(3, p=kinds / kinds.sum())
        size = rng.uniform(cfg.size_min, cfg.size_max) * height
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        depth = shape_depth(rng, cfg)
        mask = np.zeros((height, width), bool)
        if kind == 0:  # a star-shaped polygon
            n = int(rng.integers(3, 9))
            angles = np.sort(rng.uniform(0, 2 * np.pi, n))
            radii = size / 2 * rng.uniform(0.4, 1.0, n)
            rr, cc = draw_polygon(cy + radii * np.sin(angles), cx + radii * np.cos(angles), (height, width))
            mask[rr, cc] = True
            place(mask, depth)
        elif kind == 1:
            rr, cc = draw_ellipse(cy, cx, size / 2 * rng.uniform(0.3, 1.0), size / 2 * rng.uniform(0.3, 1.0),
                                  (height, width), rotation=rng.uniform(0, np.pi))
            mask[rr, cc] = True
            place(mask, depth)
        else:  # a slanted rectangle: depth varies across it
            half_w, half_h = size / 2 * rng.uniform(0.5, 1.5), size / 2 * rng.uniform(0.5, 1.0)
            a = rng.uniform(0, np.pi)
            corners = np.array([[-half_w, -half_h], [half_w, -half_h], [half_w, half_h], [-half_w, half_h]])
            rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            pts = corners @ rot.T + [cx, cy]
            rr, cc = draw_polygon(pts[:, 1], pts[:, 0], (height, width))
            mask[rr, cc] = True
            place(mask, plane(depth))
    return sorted(layers, key=lambda layer: -layer.key_depth)  # stable: ties keep drawing order


def visible_depth(layers: list[Layer], height: int, width: int) -> np.ndarray:
    """The (H, W) float32 ground truth: the front-most layer's depth; 0 where there is none."""
    depth = np.zeros((height, width), np.float32)
    for layer in layers:
        depth[layer.mask] = layer.depth[layer.mask]
    return depth


def draw_layout(rng: np.random.Generator, height: int, width: int, cfg: LayoutConfig) -> np.ndarray:
    """A random (H, W) float32 depth map in metres; 0 where there is nothing."""
    return visible_depth(draw_layers(rng, height, width, cfg), height, width)


def shadow(back: Layer, fronts: list[Layer], parallax: tuple[float, float]) -> np.ndarray:
    """(H, W) bool: where the projector's light to ``back`` is stopped by a nearer layer.

    The ray that lands at pixel p of a plane at Z_b meets a plane at Z_f at
    p + parallax (1/Z_f - 1/Z_b) (the dots slide by parallax / Z); integer pixels.
    """
    height, width = back.mask.shape
    out = np.zeros((height, width), bool)
    rows, cols = np.nonzero(back.mask)
    z_back = back.depth[rows, cols]
    for front in fronts:
        shift = 1.0 / front.depth[rows, cols] - 1.0 / z_back
        qr = np.rint(rows + parallax[1] * shift).astype(np.int64)
        qc = np.rint(cols + parallax[0] * shift).astype(np.int64)
        inside = (qr >= 0) & (qr < height) & (qc >= 0) & (qc < width)
        hit = np.zeros(rows.size, bool)
        hit[inside] = front.mask[qr[inside], qc[inside]] & (front.depth[qr[inside], qc[inside]] < z_back[inside])
        out[rows[hit], cols[hit]] = True
    return out


def blurred(mask: np.ndarray, psf: np.ndarray) -> np.ndarray:
    """The fraction of each pixel's light that comes from inside ``mask`` (mask * PSF).

    Convolved over the mask's bounding box grown by the PSF's size, not the whole frame:
    the same values (up to rounding) where a shape is small, exact zeros beyond its
    reach, and a fraction of the memory traffic at the full camera.
    """
    out = np.zeros(mask.shape)
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if rows.size == 0:
        return out
    (height, width), (ph, pw) = mask.shape, psf.shape
    r0, r1 = max(rows[0] - ph, 0), min(rows[-1] + ph + 1, height)
    c0, c1 = max(cols[0] - pw, 0), min(cols[-1] + pw + 1, width)
    window = fftconvolve(mask[r0:r1, c0:c1].astype(np.float64), psf, mode="same")
    out[r0:r1, c0:c1] = np.clip(window, 0.0, 1.0)
    return out


def bank_levels(depths: np.ndarray, z: np.ndarray, u: float) -> np.ndarray:
    """The index into the bank's ``depths`` each pixel of depth ``z`` is imaged from: the
    nearer or the farther bank depth around it, the farther with its weight in 1/Z. One
    uniform ``u`` per layer, so a slanted layer changes level along a line, not pixel by
    pixel."""
    inverse = 1.0 / depths  # decreasing
    k = np.clip(np.searchsorted(-inverse, -1.0 / z, side="right") - 1, 0, len(inverse) - 2)
    w = np.clip((inverse[k] - 1.0 / z) / (inverse[k] - inverse[k + 1]), 0.0, 1.0)
    return k + (w > u)


def bank_response(bank: Bank, speed: int, phase: int, z: np.ndarray, level: np.ndarray, rows: np.ndarray,
                  cols: np.ndarray) -> np.ndarray:
    """(C, N) the bank's events at the listed pixels for surfaces at depth ``z``, each from
    its bank ``level``, shifted by the parallax between the two depths in whole pixels."""
    px, py = bank.parallax
    shift = 1.0 / z - 1.0 / bank.depths[level]
    r = np.rint(rows - py * shift).astype(np.int64) + bank.margin
    c = np.rint(cols - px * shift).astype(np.int64) + bank.margin
    frames = bank.frames[speed, :, phase]  # (D, C, H + 2m, W + 2m)
    r = np.clip(r, 0, frames.shape[-2] - 1)
    c = np.clip(c, 0, frames.shape[-1] - 1)
    return np.moveaxis(frames[level, :, r, c], -1, 0)


def nearest_level(depths: np.ndarray, layer: Layer) -> int:
    """The index of the bank depth nearest the layer (in 1/Z): whose PSF blurs its coverage."""
    return int(np.argmin(np.abs(1.0 / depths - 1.0 / layer.key_depth)))


def layer_psf(bank: Bank, layer: Layer) -> np.ndarray:
    """The PSF of the bank depth nearest the layer (in 1/Z)."""
    return bank.psfs[nearest_level(bank.depths, layer)]


def image_layers(bank: Bank, layers: list[Layer], speed: int, phase: int, rng: np.random.Generator) -> np.ndarray:
    """The (C, H, W) event frame of a layout: layers composited back to front."""
    background = bank.crop(bank.background[speed, phase])
    out = background.copy()
    for i, layer in enumerate(layers):
        psf = layer_psf(bank, layer)
        hides = blurred(layer.mask, psf)
        lit = blurred(layer.mask & ~shadow(layer, layers[i + 1:], bank.parallax), psf)
        rows, cols = np.nonzero(hides > 0.0)
        u = rng.uniform(size=rows.size)
        shows_dots = u < lit[rows, cols]
        shows_dark = ~shows_dots & (u < hides[rows, cols])
        r, c = rows[shows_dots], cols[shows_dots]
        z = layer.depth[r, c]
        out[:, r, c] = bank_response(bank, speed, phase, z, bank_levels(bank.depths, z, rng.uniform()), r, c)
        out[:, rows[shows_dark], cols[shows_dark]] = background[:, rows[shows_dark], cols[shows_dark]]
    return out


def fill_from_bank(bank: Bank, depth: np.ndarray, speed: int, phase: int,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """The (C, H, W) event frame of a depth map taken as one surface (no occlusion, no
    shadows, every pixel lit): the bank's response at each pixel's depth. Background
    pixels (depth 0) get the bank's noise-only frame."""
    rng = rng or np.random.default_rng(0)
    out = bank.crop(bank.background[speed, phase]).copy()
    rows, cols = np.nonzero(depth > 0)
    if rows.size:
        z = depth[rows, cols].astype(np.float64)
        level = bank_levels(bank.depths, z, rng.uniform())
        out[:, rows, cols] = bank_response(bank, speed, phase, z, level, rows, cols)
    return out


def augment(frame: np.ndarray, depth: np.ndarray, cfg: AugmentConfig, window: float,
            rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-noise events and flips (see :class:`AugmentConfig` for when flips are valid)."""
    if cfg.noise_rate > 0:  # count (C = 1) or polarity (C = 2, the rate split between ON and OFF)
        frame = frame + rng.poisson(cfg.noise_rate * window / frame.shape[0], size=frame.shape).astype(np.float32)
    if rng.uniform() < cfg.flip_horizontal:
        frame, depth = frame[:, :, ::-1], depth[:, ::-1]
    if rng.uniform() < cfg.flip_vertical:
        frame, depth = frame[:, ::-1, :], depth[::-1, :]
    return np.ascontiguousarray(frame, dtype=np.float32), np.ascontiguousarray(depth)


def compose_sample(bank: Bank, recipe: Recipe, index: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Sample ``index`` of a composed recipe: (event frame, depth, seed)."""
    seed = int(np.random.SeedSequence([recipe.seed, 2, index]).generate_state(1)[0])
    rng = np.random.default_rng(seed)
    _, height, width = bank.shape
    speed = int(rng.integers(bank.frames.shape[0]))
    phase = int(rng.integers(bank.frames.shape[2]))
    layers = draw_layers(rng, height, width, recipe.layout)
    frame = image_layers(bank, layers, speed, phase, rng)
    frame, depth = augment(frame, visible_depth(layers, height, width), recipe.augment, recipe.sequence.window, rng)
    return frame, depth, seed
