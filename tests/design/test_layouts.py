"""The design's layouts are imaged as the factory images its training samples: the torch
formation is the expectation of :func:`optisim.factory.compose.image_layers` over its
draws (which pixels show a layer, which bank depth a layer takes), with the parallax
shifts, the blur spilling across silhouettes and the projector's shadows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optisim.design.layouts import Window, image_layouts, layout_stack, parallax_room
from optisim.factory.bank import Bank
from optisim.factory.compose import Layer, image_layers

VIEW = (40, 56)
DEPTHS = np.array([0.8, 1.6])
PARALLAX = (8.0, 0.0)
BANK_MARGIN = 8


def _bank(rng: np.random.Generator) -> Bank:
    """Event frames of two walls (arbitrary counts: the formation, not the walls, is tested)
    and their PSFs (a small and a large blur, unit sum)."""
    h, w = VIEW[0] + 2 * BANK_MARGIN, VIEW[1] + 2 * BANK_MARGIN
    frames = rng.poisson(2.0, (1, len(DEPTHS), 1, 1, h, w)).astype(np.float32)
    yy, xx = np.mgrid[-5:6, -5:6]
    psfs = np.stack([np.exp(-(yy**2 + xx**2) / (2 * s**2)) for s in (1.0, 2.5)])
    psfs /= psfs.sum(axis=(1, 2), keepdims=True)
    return Bank(frames, np.zeros((1, 1, 1, h, w), np.float32), DEPTHS, PARALLAX, psfs, BANK_MARGIN, "test")


def _layers() -> list[Layer]:
    """A far wall between the two bank depths (its level drawn, its dots shifted), a square
    near, and a bar nearer still whose shadow falls on both."""
    square, bar = np.zeros(VIEW, bool), np.zeros(VIEW, bool)
    square[12:28, 20:36] = True
    bar[5:35, 30:33] = True
    return [Layer(np.ones(VIEW, bool), np.full(VIEW, 1.5)), Layer(square, np.full(VIEW, 1.0)),
            Layer(bar, np.full(VIEW, 0.8))]


def _ours(bank: Bank, window: Window, layers: list[Layer], rng: np.random.Generator) -> np.ndarray:
    wy, wx = window.walls
    m = bank.margin
    walls = torch.from_numpy(bank.frames[0, :, 0, 0, wy.start + m:wy.stop + m, wx.start + m:wx.stop + m])
    stack = layout_stack([layers], VIEW, window, DEPTHS, PARALLAX, rng)
    psfs = torch.from_numpy(bank.psfs)
    return image_layouts(walls.double(), psfs, stack, window, 1, 1)[0, 0].numpy()


def test_the_design_images_a_layout_as_the_factory_does_in_expectation():
    rng = np.random.default_rng(0)
    bank = _bank(rng)
    layers = _layers()
    room = parallax_room(PARALLAX, DEPTHS, (8, 8))
    assert room == (0, 5)  # one depth step of parallax: 8 px m x 0.625 / m
    window = Window(y=10, x=14, height=20, width=28, room_y=room[0], room_x=room[1], margin=6)
    view = (slice(window.y, window.y + window.height), slice(window.x, window.x + window.width))
    theirs = np.stack([image_layers(bank, layers, 0, 0, rng)[0][view] for _ in range(4000)])
    ours = np.stack([_ours(bank, window, layers, rng) for _ in range(400)])
    error = np.sqrt(theirs.var(0) / len(theirs) + ours.var(0) / len(ours))
    # a floor of 1e-3 events: where the blur's far tail leaves a layer's coverage 1 - 1e-4,
    # 4000 draws all show it and their spread reads zero
    z = np.abs(theirs.mean(0) - ours.mean(0)) / np.maximum(error, 1e-3)
    assert np.mean(z < 3) > 0.99 and z.max() < 5.5  # equal within the Monte Carlo error


def test_a_pixel_shows_a_layer_by_its_blurred_coverage_and_no_dots_in_its_shadow():
    """Inside a layer and far from its edge a pixel shows its dots only, far outside what lies
    behind; where a nearer layer stops the projector's light (a band parallax x (1/Z1 - 1/Z2)
    = 5 px wide beside its edge) the far wall shows almost nothing: only the blur of the lit
    wall and the near layer's dots reach in."""
    bank = _bank(np.random.default_rng(1))
    right = np.zeros(VIEW, bool)
    right[:, 28:] = True
    near = Layer(right, np.full(VIEW, 0.8))
    far = Layer(np.ones(VIEW, bool), np.full(VIEW, 1.6))
    window = Window(y=10, x=8, height=20, width=40, room_y=0, room_x=5, margin=6)
    frame = _ours(bank, window, [far, near], np.random.default_rng(2))
    walls = bank.frames[0, :, 0, 0, BANK_MARGIN:-BANK_MARGIN, BANK_MARGIN:-BANK_MARGIN]
    rows = slice(window.y, window.y + window.height)
    view = lambda a, b: slice(a - window.x, b - window.x)  # noqa: E731  (view columns a..b-1)
    assert np.allclose(frame[:, view(8, 15)], walls[1, rows, 8:15])  # the far wall's own dots
    assert np.allclose(frame[:, view(34, 48)], walls[0, rows, 34:48])  # the near layer's own dots
    band = frame[:, view(24, 27)].mean() / walls[1, rows, 24:27].mean()
    assert band < 0.35  # 5 px of shadow at cols 23-27: lit would read about 1
    lit = frame[:, view(16, 21)].mean() / walls[1, rows, 16:21].mean()
    assert lit > 0.9
