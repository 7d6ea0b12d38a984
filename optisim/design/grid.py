"""The mask as a grid of printable cells: which cells may open, the starting grid and its
logits, the soft printability penalties the optimiser adds to its loss, the projection of
a binary grid onto what :func:`optisim.apertures.check_printability` accepts, and the SVG
of the result.

The grid spans the 9 mm frame's bounding square (13 x 13 like Levin's and Zhou's masks, or
a free-form grid of cells one nozzle wide); only cells inside the disc, one nozzle in
from its edge, may open, so the rim stays whole and holds every opaque piece.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy import ndimage

from ..apertures.core import FRAME_DIAMETER_MM

def free_grid(nozzle_mm: float) -> int:
    """Cells per side when each cell is at least one nozzle wide (odd, so a cell is centred)."""
    n = int(FRAME_DIAMETER_MM // nozzle_mm)
    return n if n % 2 else n - 1


def allowed_cells(grid: int, nozzle_mm: float) -> np.ndarray:
    """(grid, grid) bool: cells wholly inside the disc shrunk by one nozzle (the rim)."""
    cell = FRAME_DIAMETER_MM / grid
    edges = np.arange(grid + 1) * cell - FRAME_DIAMETER_MM / 2
    far = np.maximum(np.abs(edges[:-1]), np.abs(edges[1:]))  # farthest coordinate of each cell, per axis
    corner = np.hypot(far[:, None], far[None, :])
    return corner <= FRAME_DIAMETER_MM / 2 - nozzle_mm + 1e-9


def initial_grid(init: str, grid: int, nozzle_mm: float, seed: int = 0) -> np.ndarray:
    """Transmission (grid, grid) in [0, 1] of the starting mask ``init`` (row 0 at the top):
    ``"random"`` (each cell open with probability 1/2), or any mask :func:`load_aperture`
    reads (a built-in name, an SVG or mesh file: an earlier design's ``mask.svg``, to refine
    it), its open share per cell, from a raster of 8 x 8 samples per cell."""
    from ..apertures import load_aperture

    if init == "random":
        rng = np.random.default_rng(seed)
        start = (rng.uniform(size=(grid, grid)) < 0.5).astype(np.float64)
    else:
        start = load_aperture(init).raster(grid * 8).reshape(grid, 8, grid, 8).mean(axis=(1, 3))
    return start * allowed_cells(grid, nozzle_mm)


def to_logits(transmission: np.ndarray, magnitude: float, rng: np.random.Generator) -> np.ndarray:
    """Logits of a starting transmission in [0, 1]: +-``magnitude`` for open and opaque
    cells, linear between, with a little noise so ties (and symmetry) break."""
    return magnitude * (2 * np.asarray(transmission, dtype=np.float64) - 1) + rng.normal(0, 0.1, np.shape(transmission))


def corner_contacts(t: torch.Tensor) -> torch.Tensor:
    """Soft count of 2 x 2 blocks whose open (or opaque) cells touch only at a corner."""
    a, b, c, d = t[:-1, :-1], t[:-1, 1:], t[1:, :-1], t[1:, 1:]
    # open a, d with opaque b, c is also opaque b, c touching at a point: one term per diagonal
    return (a * d * (1 - b) * (1 - c) + b * c * (1 - a) * (1 - d)).sum()


def single_islands(t: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """Soft count of opaque cells inside the allowed region with all four neighbours open."""
    p = torch.nn.functional.pad(t, (1, 1, 1, 1))
    neighbours = p[:-2, 1:-1] * p[2:, 1:-1] * p[1:-1, :-2] * p[1:-1, 2:]
    return ((1 - t) * neighbours * allowed).sum()


def project_printable(grid: np.ndarray, allowed: np.ndarray, score: np.ndarray, min_open: float,
                      disc_cells: float) -> np.ndarray:
    """The nearest binary grid without corner contacts or opaque islands, open enough.

    Contacts are closed at the open cell of lowest ``score`` (the logit); opaque pieces
    not reaching the rim are opened; if throughput falls short, the most wanted
    closed cells open one at a time as long as that creates no new problem.
    """
    g = (grid > 0.5) & allowed
    for _ in range(4 * g.size):
        changed = False
        for i in range(g.shape[0] - 1):
            for j in range(g.shape[1] - 1):
                block = g[i:i + 2, j:j + 2]
                if block[0, 0] == block[1, 1] and block[0, 1] == block[1, 0] and block[0, 0] != block[0, 1]:
                    cells = [(i, j), (i + 1, j + 1)] if block[0, 0] else [(i, j + 1), (i + 1, j)]
                    weakest = min(cells, key=lambda c: score[c])
                    g[weakest] = False
                    changed = True
        # opaque pieces (4-connected) must reach the rim: the cells outside ``allowed``
        opaque = ~g
        labels, count = ndimage.label(opaque)
        held = set(np.unique(labels[~allowed])) - {0}
        for k in range(1, count + 1):
            if k not in held:
                g[labels == k] = True
                changed = True
        if not changed:
            break
    order = np.argsort(-score, axis=None)
    for flat in order:
        if g.sum() / disc_cells >= min_open:
            break
        c = np.unravel_index(flat, g.shape)
        if g[c] or not allowed[c]:
            continue
        trial = g.copy()
        trial[c] = True
        if not has_problem(trial, allowed):
            g = trial
    return g


def has_problem(g: np.ndarray, allowed: np.ndarray) -> bool:
    a, b, c, d = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    if np.any((a == d) & (b == c) & (a != b)):
        return True
    labels, count = ndimage.label(~g)
    held = set(np.unique(labels[~allowed])) - {0}
    return len(held) < count


def diff_penalties(t: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """Soft corner contacts plus single-cell islands."""
    return corner_contacts(t) + single_islands(t, allowed)


def asymmetry(t: torch.Tensor) -> torch.Tensor:
    return (t - t.flip(0, 1)).abs().sum() / t.sum().clamp_min(1e-6)


def disc_cells(grid: int) -> float:
    """The 9 mm disc's area in cells."""
    return math.pi / 4 * grid**2


def grid_svg(grid: np.ndarray, title: str, description: str) -> str:
    """An SVG mask (the format of ``apertures/``) with one white rect per open cell."""
    n = grid.shape[0]
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<svg xmlns="http://www.w3.org/2000/svg" width="9mm" height="9mm" viewBox="-4.5 -4.5 9 9">',
             f"  <title>{title}</title>", f"  <desc>{description}</desc>",
             "  <!-- Mask seen from the sensor side, in mm. White = open, black = opaque, painted in order. -->",
             '  <rect x="-4.5" y="-4.5" width="9" height="9" fill="black"/>',
             f"  <!-- {n} x {n} grid spanning the disc's bounding square: cells of 9/{n} mm; row 0 at the top. -->",
             f'  <g fill="white" transform="translate(-4.5 -4.5) scale({FRAME_DIAMETER_MM / n!r})">']
    for i in range(n):
        lines.append(f"    <!-- row {i:2d} {''.join('1' if v else '0' for v in grid[i])} -->")
        lines += [f'    <rect x="{j}" y="{i}" width="1" height="1"/>' for j in range(n) if grid[i, j]]
    lines += ["  </g>", "</svg>", ""]
    return "\n".join(lines)
