"""Composed samples: random depth layouts filled pixel by pixel from the event-frame bank.

A layout is a depth map: shapes (random polygons, ellipses, slanted rectangles) at
random depths, the nearest winning where they overlap (occlusion), on a blank
background (no return, depth 0, as in the paper) or, sometimes, a wall. Each pixel of
depth Z takes the bank's response at Z: the two bank depths around Z are blended
linearly in 1/Z, each shifted first by the projector's parallax between its depth and
Z (the dot pattern slides by f_px * baseline * (1/Z - 1/Z_k)), so the dots of the two
agree and only the blur changes across the blend.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates
from skimage.draw import ellipse as draw_ellipse
from skimage.draw import polygon as draw_polygon

from .bank import Bank
from .recipe import AugmentConfig, LayoutConfig, Recipe


def draw_layout(rng: np.random.Generator, height: int, width: int, cfg: LayoutConfig) -> np.ndarray:
    """A random (H, W) float32 depth map in metres; 0 where there is nothing."""
    nearest = np.full((height, width), np.inf)
    yy, xx = np.mgrid[0:height, 0:width]

    def plane(depth: float) -> np.ndarray:
        """A depth ramp through ``depth`` at a random point, up to slant_max per width."""
        gx, gy = rng.uniform(-1, 1, 2) * cfg.slant_max / width
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        return depth + gx * (xx - cx) + gy * (yy - cy)

    def place(mask: np.ndarray, depth: np.ndarray | float) -> None:
        depth = np.clip(np.broadcast_to(depth, mask.shape), cfg.depth_min, cfg.depth_max)
        closer = mask & (depth < nearest)
        nearest[closer] = depth[closer]

    if rng.uniform() < cfg.background_wall:
        # a wall at any depth of the range: were walls only far, a surface filling the
        # view would read as far whatever its blur
        place(np.ones((height, width), bool), plane(rng.uniform(cfg.depth_min, cfg.depth_max)))
    kinds = np.array([cfg.polygon, cfg.ellipse, cfg.slanted])
    for _ in range(int(rng.integers(cfg.shapes_min, cfg.shapes_max + 1))):
        kind = rng.choice(3, p=kinds / kinds.sum())
        size = rng.uniform(cfg.size_min, cfg.size_max) * height
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        depth = 1.0 / rng.uniform(1.0 / cfg.depth_max, 1.0 / cfg.depth_min)  # uniform in blur, like the bank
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
    return np.where(np.isfinite(nearest), nearest, 0.0).astype(np.float32)


def _shifted(frame: np.ndarray, dx: np.ndarray, dy: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``frame`` (C, H, W) sampled at (row - dy, col - dx) for the listed pixels (bilinear)."""
    coords = np.stack([rows - dy, cols - dx])
    return np.stack([map_coordinates(c, coords, order=1, mode="nearest") for c in frame])


def fill_from_bank(bank: Bank, depth: np.ndarray, speed: int, phase: int) -> np.ndarray:
    """The (C, H, W) event frame of a layout: the bank's response at each pixel's depth.

    Background pixels (depth 0) get the bank's noise-only frame.
    """
    out = bank.background[speed, phase].copy()
    rows, cols = np.nonzero(depth > 0)
    if rows.size == 0:
        return out
    z = depth[rows, cols].astype(np.float64)
    inverse = 1.0 / bank.depths  # decreasing
    # bracketing bank depths, and the blend weight, in 1/Z
    k = np.clip(np.searchsorted(-inverse, -1.0 / z, side="right") - 1, 0, len(inverse) - 2)
    w = np.clip((inverse[k] - 1.0 / z) / (inverse[k] - inverse[k + 1]), 0.0, 1.0)
    px, py = bank.parallax
    value = np.zeros((out.shape[0], rows.size), np.float64)
    for j in (0, 1):
        kj = k + j
        weight = w if j else 1.0 - w
        dx = px * (1.0 / z - inverse[kj])
        dy = py * (1.0 / z - inverse[kj])
        for level in np.unique(kj):
            sel = kj == level
            if np.any(weight[sel] > 0):
                sampled = _shifted(bank.frames[speed, level, phase], dx[sel], dy[sel], rows[sel], cols[sel])
                value[:, sel] += weight[sel] * sampled
    out[:, rows, cols] = value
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
    depth = draw_layout(rng, height, width, recipe.layout)
    frame = fill_from_bank(bank, depth, speed, phase)
    frame, depth = augment(frame, depth, recipe.augment, recipe.sequence.window, rng)
    return frame, depth, seed
