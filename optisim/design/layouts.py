"""Layouts imaged in torch as the factory images them, so the design trains on the data its
benchmark trains on.

:func:`optisim.factory.compose.image_layers` composes a layout's layers back to front from
the bank's wall frames: each layer's dots are the frame of one bank depth around its own
(the nearer or the farther, weighted in 1/Z) shifted by the projector's parallax to the
layer's depth, its coverage is its mask blurred by its PSF (the near object's dots spill
across its silhouette and it hides what lies behind), and a nearer layer's projector
shadow leaves no dots. :func:`image_layouts` is the same formation on the design's walls
seen through the mask being optimised, in expectation over which pixels show a layer
(the factory draws that per pixel; here a pixel shows ``lit`` of the layer's dots and
``1 - hides`` of what lies behind), so the gradient reaches the mask through the walls'
PSFs and through the blurred coverage alike. The level choice per layer is drawn as the
factory draws it (never a blend of two dot patterns), and the ground truth is each
pixel's own depth, not the level's.

The numpy part (:func:`layout_stack`: layers, shadows, levels, the parallax gathers) does
not depend on the mask; the torch part (:func:`image_layouts`) is the formation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
import torch.nn.functional as F

from ..factory.compose import Layer, bank_levels, nearest_level, shadow, visible_depth
from .differentiable import same_convolution


@dataclasses.dataclass(frozen=True)
class Window:
    """Where a batch is imaged, in pixels of the full frame: the training window
    (``y``, ``x``, ``height``, ``width``), the walls' reach beyond it for the parallax
    gathers (``room_y``, ``room_x``) and the margin of half a PSF around both (the light of
    what lies outside)."""

    y: int
    x: int
    height: int
    width: int
    room_y: int
    room_x: int
    margin: int

    @property
    def walls(self) -> tuple[slice, slice]:
        """The frame's pixels the wall frames cover (the window and its room)."""
        return (slice(self.y - self.room_y, self.y + self.height + self.room_y),
                slice(self.x - self.room_x, self.x + self.width + self.room_x))

    @property
    def coverage(self) -> tuple[slice, slice]:
        """The frame's pixels whose coverage can blur into the window."""
        m = self.margin
        return slice(self.y - m, self.y + self.height + m), slice(self.x - m, self.x + self.width + m)


def parallax_room(parallax: tuple[float, float], depths: np.ndarray, available: tuple[int, int]) -> tuple[int, int]:
    """Pixels the walls must reach beyond the window so that every parallax gather lands on
    them: the parallax of the widest step between neighbouring depths, per axis, at most
    what the frame leaves (``available``; a gather beyond is clamped to the edge)."""
    step = float(np.max(np.abs(np.diff(1.0 / np.asarray(depths))))) if len(depths) > 1 else 0.0
    need = [int(math.ceil(abs(p) * step)) for p in (parallax[1], parallax[0])]
    return min(need[0], available[0]), min(need[1], available[1])


@dataclasses.dataclass(frozen=True)
class LayerStack:
    """What :func:`image_layouts` needs of a batch's layouts, back to front per layout."""

    owner: torch.Tensor
    """(N,) the layout each layer belongs to."""
    level: torch.Tensor
    """(N,) the design depth whose PSF blurs the layer's coverage (nearest its key depth in 1/Z)."""
    hides: torch.Tensor
    """(N, Ch, Cw) the layer's mask on the coverage region."""
    lit: torch.Tensor
    """(N, Ch, Cw) its mask less the nearer layers' projector shadows."""
    gather: torch.Tensor
    """(N, H, W) per window pixel, the flat index into the (K, Eh, Ew) wall frames of the
    dots the layer shows there (its level's frame, shifted by the parallax)."""
    depth: torch.Tensor
    """(B, H, W) ground truth: the front-most layer's depth, 0 where there is none."""


def layout_stack(layouts: list[list[Layer]], frame: tuple[int, int], window: Window, depths: np.ndarray,
                 parallax: tuple[float, float], rng: np.random.Generator) -> LayerStack:
    """The layers of ``layouts`` (each back to front, on the full ``frame`` of H x W pixels)
    prepared for :func:`image_layouts` in ``window``: coverage, shadows, levels and gathers."""
    cy, cx = window.coverage
    wy, wx = window.walls
    eh, ew = wy.stop - wy.start, wx.stop - wx.start
    rows, cols = np.mgrid[window.y:window.y + window.height, window.x:window.x + window.width]
    owner, level, hides, lit, gather, truth = [], [], [], [], [], []
    for b, layers in enumerate(layouts):
        for i, layer in enumerate(layers):
            z = layer.depth[rows, cols]
            k = bank_levels(depths, z, rng.uniform())
            shift = 1.0 / z - 1.0 / depths[k]
            r = np.clip(np.rint(rows - parallax[1] * shift).astype(np.int64) - wy.start, 0, eh - 1)
            c = np.clip(np.rint(cols - parallax[0] * shift).astype(np.int64) - wx.start, 0, ew - 1)
            owner.append(b)
            level.append(nearest_level(depths, layer))
            hides.append(layer.mask[cy, cx])
            lit.append((layer.mask & ~shadow(layer, layers[i + 1:], parallax))[cy, cx])
            gather.append((k * eh + r) * ew + c)
        truth.append(visible_depth(layers, *frame)[window.y:window.y + window.height, window.x:window.x + window.width])
    as_float = lambda a: torch.from_numpy(np.stack(a).astype(np.float32))  # noqa: E731
    empty = (0, cy.stop - cy.start, cx.stop - cx.start)
    return LayerStack(torch.tensor(owner, dtype=torch.int64), torch.tensor(level, dtype=torch.int64),
                      as_float(hides) if hides else torch.zeros(empty), as_float(lit) if lit else torch.zeros(empty),
                      torch.from_numpy(np.stack(gather)) if gather else torch.zeros((0, window.height, window.width),
                                                                                   dtype=torch.int64),
                      torch.from_numpy(np.stack(truth).astype(np.float32)))


def to_device(stack: LayerStack, device: torch.device) -> LayerStack:
    return LayerStack(**{f.name: getattr(stack, f.name).to(device) for f in dataclasses.fields(stack)})


def blurred_coverage(coverage: torch.Tensor, psfs: torch.Tensor, level: torch.Tensor, supersample: int) -> torch.Tensor:
    """(N, h, w) masks (0 or 1 per pixel), mask i blurred by PSF ``level[i]`` of ``psfs`` (K,
    s, s) on ``supersample`` x ``supersample`` sub-pixels (the walls' pitch) and averaged back
    to pixels: the share of each pixel's light that comes from inside the mask, as
    :func:`~optisim.factory.compose.blurred`."""
    k = supersample
    fine = coverage.to(psfs.dtype).repeat_interleave(k, -2).repeat_interleave(k, -1)
    same = same_convolution(fine, psfs, level)
    return F.avg_pool2d(same[:, None], k)[:, 0].clamp(0.0, 1.0)


def image_layouts(walls: torch.Tensor, psfs: torch.Tensor, stack: LayerStack, window: Window, batch: int,
                  supersample: int) -> torch.Tensor:
    """(B, 1, H, W) expected event frames of ``batch`` layouts: ``walls`` (K, Eh, Ew) the
    walls' expected counts on the walls' region of ``window``, ``psfs`` (K, s, s) the PSFs
    at the walls' sub-pixel pitch, both through the mask; back to front, a pixel keeps
    ``1 - hides`` of what lies behind a layer and adds ``lit`` of the layer's dots."""
    m = window.margin
    coverage = blurred_coverage(torch.cat([stack.hides, stack.lit]), psfs, torch.cat([stack.level, stack.level]),
                                supersample)[:, m:m + window.height, m:m + window.width]
    coverage = coverage.to(walls.dtype)
    hides, lit = coverage[:len(stack.level)], coverage[len(stack.level):]
    dots = walls.reshape(-1)[stack.gather]  # (N, H, W)
    out = [walls.new_zeros((window.height, window.width)) for _ in range(batch)]
    for i, b in enumerate(stack.owner.tolist()):  # layers back to front within each layout
        out[b] = lit[i] * dots[i] + (1.0 - hides[i]) * out[b]
    return torch.stack(out)[:, None]
