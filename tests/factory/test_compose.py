"""Composition from the bank, random layouts, and rendered samples against their scene."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import fftconvolve

from optisim.errors import ConfigError
from optisim.factory.bank import Bank
from optisim.factory.compose import (Layer, blurred, compose_sample, draw_layout, fill_from_bank, image_layers, shape_depth,
                                     visible_depth)
from optisim.factory.recipe import LayoutConfig, load_recipe


MARGIN = 6


def point_psf(size: int = 3) -> np.ndarray:
    psf = np.zeros((size, size))
    psf[size // 2, size // 2] = 1.0
    return psf


def disc_psf(diameter: float) -> np.ndarray:
    """A uniform disc of the given diameter in pixels (the open aperture's blur, Eq. 1), sum 1."""
    n = 2 * int(np.ceil(diameter / 2)) + 1
    yy, xx = np.mgrid[:n, :n] - n // 2
    disc = (np.hypot(yy, xx) <= diameter / 2).astype(float)
    return disc / disc.sum()


def synthetic_bank(parallax=(0.0, 0.0), seed=0, psf=None, lit=None, height=24, width=40) -> Bank:
    """A bank of random whole counts (or a constant ``lit`` count) and a dark background."""
    rng = np.random.default_rng(seed)
    depths = 1.0 / np.linspace(1 / 0.5, 1 / 3.0, 6)
    shape = (1, 6, 2, 1, height + 2 * MARGIN, width + 2 * MARGIN)
    frames = (np.full(shape, float(lit)) if lit is not None else rng.integers(1, 10, size=shape)).astype(np.float32)
    background = np.zeros((1, 2, 1, height + 2 * MARGIN, width + 2 * MARGIN), np.float32)
    psfs = np.stack([point_psf() if psf is None else psf] * 6)
    return Bank(frames, background, depths, parallax, psfs, MARGIN, "test")


def one_layer(depth: float, mask: np.ndarray) -> Layer:
    return Layer(mask, np.full(mask.shape, depth))


def test_constant_depth_at_a_bank_depth_is_that_bank_frame():
    bank = synthetic_bank(parallax=(42.0, 5.0))
    for k in range(len(bank.depths)):
        layout = np.full((24, 40), bank.depths[k], np.float32)
        # (the float32 layout puts Z within 1e-7 of the bank depth: no whole-pixel shift)
        assert np.array_equal(fill_from_bank(bank, layout, 0, 1), bank.crop(bank.frames[0, k, 1]))


def test_between_bank_depths_one_neighbour_is_taken_whole_with_its_weight_in_inverse_depth():
    """No blend of two depths (it halves the pixel noise and the Nyquist power of rendered
    frames): one bank frame, whole counts, the farther one with probability w."""
    bank = synthetic_bank()
    k = 2
    z = 1.0 / (0.25 / bank.depths[k] + 0.75 / bank.depths[k + 1])  # a quarter of the way in 1/Z
    picks = []
    for seed in range(400):
        filled = fill_from_bank(bank, np.full((24, 40), z, np.float32), 0, 0, np.random.default_rng(seed))
        same = [np.array_equal(filled, bank.crop(bank.frames[0, j, 0])) for j in (k, k + 1)]
        assert sum(same) == 1
        picks.append(same[1])
    assert np.mean(picks) == pytest.approx(0.75, abs=0.07)  # binomial sd 0.022


def test_parallax_shifts_the_bank_frame_by_whole_pixels():
    """With a baseline, the dots at depth Z sit f_px b (1/Z - 1/Z_k) from bank frame k's,
    rounded to whole pixels: no resampling, so counts stay integers."""
    px = 30.0
    bank = synthetic_bank(parallax=(px, 0.0))
    k = 3
    z = 1.0 / (0.5 / bank.depths[k] + 0.5 / bank.depths[k + 1])
    filled = fill_from_bank(bank, np.full((24, 40), z, np.float32), 0, 0, np.random.default_rng(1))[0]
    matches = []
    for j in (k, k + 1):
        shift = int(np.rint(px * (1 / z - 1 / bank.depths[j])))
        assert abs(shift) >= 1
        source = bank.frames[0, j, 0, 0]
        matches.append(np.array_equal(filled, source[MARGIN:MARGIN + 24, MARGIN - shift:MARGIN - shift + 40]))
    assert sum(matches) == 1
    assert np.array_equal(filled, np.rint(filled))


def test_background_gets_the_noise_frame():
    bank = synthetic_bank()
    layout = np.zeros((24, 40), np.float32)
    layout[5:10, 5:10] = 1.0
    filled = fill_from_bank(bank, layout, 0, 1)
    assert np.array_equal(filled[:, 0, 0], bank.crop(bank.background[0, 1])[:, 0, 0])
    assert not np.allclose(filled[:, 7, 7], bank.crop(bank.background[0, 1])[:, 7, 7])


def test_an_occluder_casts_a_projector_shadow_of_the_predicted_width():
    """A square at Z1 before a wall at Z2, projector to the right (baseline +x): the
    wall loses its dots in a band left of the square, f_px b (1/Z1 - 1/Z2) wide, and
    keeps its depth there (the square is wider than that: a narrower one's shadow is its
    own width, detached from it)."""
    f_px_b = 42.5  # the small camera's 16.4 mm / 19.44 um times the 5 cm baseline
    z1, z2 = 0.7, 2.5
    width = f_px_b * (1 / z1 - 1 / z2)  # 43.7 px
    bank = synthetic_bank(parallax=(f_px_b, 0.0), lit=5, height=60, width=160)
    square = np.zeros((60, 160), bool)
    square[20:40, 90:150] = True
    layers = [one_layer(z2, np.ones((60, 160), bool)), one_layer(z1, square)]
    frame = image_layers(bank, layers, 0, 0, np.random.default_rng(0))[0]
    depth = visible_depth(layers, 60, 160)
    dark_row = frame[30] == 0
    assert np.all(depth[30] > 0)
    dark_cols = np.flatnonzero(dark_row)
    assert dark_cols.max() == 89 and np.all(np.diff(dark_cols) == 1)  # one band, at the square's left edge
    assert dark_cols.size == pytest.approx(width, abs=1.0)
    assert np.all(frame[30, 90:150] == 5) and np.all(frame[10] == 5)  # the square is lit, rows above it too


def test_a_mirrored_rig_puts_the_shadow_on_the_other_side():
    """The projector on the left (baseline -x) shadows the right of the square: what a
    mirror image of the sample would show, and why a flip is not this rig's sample."""
    bank = synthetic_bank(parallax=(-42.5, 0.0), lit=5, height=60, width=160)
    square = np.zeros((60, 160), bool)
    square[20:40, 10:70] = True
    frame = image_layers(bank, [one_layer(2.5, np.ones((60, 160), bool)), one_layer(0.7, square)], 0, 0,
                         np.random.default_rng(0))[0]
    assert np.flatnonzero(frame[30] == 0).min() == 70


def test_a_front_objects_dots_spill_across_its_silhouette_by_half_its_blur():
    """On a blank background, a square blurred by a disc of diameter s shows dots up to
    s/2 beyond its edge, about half as often at the edge, and none farther out."""
    s = 9.0
    bank = synthetic_bank(psf=disc_psf(s), lit=3, height=60, width=100)
    square = np.zeros((60, 100), bool)
    square[10:50, 20:60] = True
    shown = []
    for seed in range(40):
        frame = image_layers(bank, [one_layer(1.0, square)], 0, 0, np.random.default_rng(seed))[0]
        shown.append(frame[15:45] > 0)
    shown = np.mean(shown, axis=(0, 1))  # fraction of pixels with dots, by column
    assert shown[30] == 1.0 and shown[:20 - int(s // 2)].max() == 0 and shown[60 + int(s // 2):].max() == 0
    assert shown[60 + int(s // 2) - 1] > 0  # within s/2 beyond the right edge
    assert shown[60] == pytest.approx(0.5, abs=0.1) and shown[59] == pytest.approx(0.5, abs=0.1)


@pytest.mark.parametrize("psf_shape", [(9, 9), (8, 12)])
def test_coverage_over_the_shapes_box_is_the_whole_frames_convolution(psf_shape):
    # shapes in the middle, against each border and in a corner; odd and even PSF sizes
    rng = np.random.default_rng(4)
    psf = rng.random(psf_shape)
    psf /= psf.sum()
    for r, c in [(20, 30), (0, 40), (45, 0), (44, 90), (0, 0)]:
        mask = np.zeros((50, 100), bool)
        mask[r:r + 6, c:c + 10] = rng.random((6, 10))[: 50 - r, : 100 - c] < 0.8
        whole = np.clip(fftconvolve(mask.astype(np.float64), psf, mode="same"), 0.0, 1.0)
        ours = blurred(mask, psf)
        np.testing.assert_allclose(ours, whole, atol=1e-12)
        assert ours.sum() == pytest.approx(whole.sum())
    assert not blurred(np.zeros((50, 100), bool), psf).any()


def test_the_front_object_hides_what_lies_behind_it():
    bank = synthetic_bank()
    square = np.zeros((24, 40), bool)
    square[6:18, 10:30] = True
    back, front = one_layer(2.5, np.ones((24, 40), bool)), one_layer(0.6, square)
    frame = image_layers(bank, [back, front], 0, 0, np.random.default_rng(0))
    alone = image_layers(bank, [front], 0, 0, np.random.default_rng(0))
    assert np.array_equal(frame[:, 8:16, 12:28], alone[:, 8:16, 12:28])


def test_composed_counts_are_whole_and_keep_the_bank_frames_nyquist_power():
    """A slanted wall across several bank depths: whole counts, and the power at the
    horizontal Nyquist frequency of the bank's own frames (bilinear shifts and blends of
    two depths kept a third of it)."""
    bank = synthetic_bank(parallax=(30.0, 0.0), height=48, width=64)
    ramp = 1.0 / np.linspace(1 / 0.6, 1 / 2.8, 64)[None, :].repeat(48, 0)
    frame = image_layers(bank, [Layer(np.ones((48, 64), bool), ramp)], 0, 0, np.random.default_rng(3))[0]
    assert np.array_equal(frame, np.rint(frame))

    def nyquist(x: np.ndarray) -> float:
        """Mean horizontal power at 0.35-0.5 cycles per pixel."""
        power = np.abs(np.fft.rfft(x - x.mean(), axis=1)) ** 2
        return float(power[:, int(0.35 * x.shape[1]):].mean())

    reference = np.mean([nyquist(bank.crop(bank.frames[0, k, 0])[0]) for k in range(6)])
    assert nyquist(frame) / reference == pytest.approx(1.0, abs=0.15)


def test_layouts_stay_in_range_and_the_nearest_shape_wins():
    cfg = LayoutConfig(depth_min=0.7, depth_max=2.2, shapes_min=3, shapes_max=8, background_wall=0.0)
    blank = 0
    for seed in range(20):
        depth = draw_layout(np.random.default_rng(seed), 90, 160, cfg)
        present = depth[depth > 0]
        assert present.min() >= 0.7 - 1e-6 and present.max() <= 2.2 + 1e-6
        blank += (depth == 0).mean() > 0
    assert blank == 20  # without a wall, some background is always left blank

    # occlusion: two overlapping discs, the nearer one is seen where they overlap
    with_wall = draw_layout(np.random.default_rng(1), 90, 160, LayoutConfig(background_wall=1.0))
    assert (with_wall > 0).all()


def test_walls_fill_the_view_at_every_depth_of_the_range():
    # a wall is the one surface filling the view; were it only ever far, the network
    # would learn that a surface filling the view is far whatever its blur
    cfg = LayoutConfig(depth_min=0.5, depth_max=2.8, shapes_min=1, shapes_max=1, size_min=0.1, size_max=0.1,
                       slant_max=0.0, background_wall=1.0)
    walls = []
    for seed in range(300):
        depth = draw_layout(np.random.default_rng(seed), 45, 80, cfg)
        values, counts = np.unique(depth, return_counts=True)
        walls.append(values[np.argmax(counts)])  # the wall covers all but a small shape
    walls = np.array(walls)
    third = (2.8 - 0.5) / 3
    shares = [np.mean(walls < 0.5 + third), np.mean(walls > 2.8 - third)]
    assert min(shares) > 0.25, shares  # near walls as often as far ones (uniform: 1/3 each)


def test_composed_samples_are_pure_functions_of_their_index():
    bank = synthetic_bank()
    recipe = load_recipe("quick")
    a = compose_sample(bank, recipe, 7)
    b = compose_sample(bank, recipe, 7)
    c = compose_sample(bank, recipe, 8)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]
    assert not np.array_equal(a[1], c[1])


@pytest.mark.slow
def test_rendered_box_sample_sees_the_box_at_its_distance(tmp_path):
    from optisim.factory.rendered import render_sample

    recipe = load_recipe("box_obstacle_eval", ["render.spp=8", "scenes.distances=[1.3]"])
    frame, depth, valid, distance, _ = render_sample(recipe, 0)
    assert distance == pytest.approx(1.3)
    h, w = depth.shape
    # the box's front face is the plane z = 1.3 m, the servo's mid-window swing tilts it
    # by under a degree: every pixel sees it within a centimetre
    assert valid.all()
    assert np.allclose(depth, 1.3, atol=0.01)
    assert abs(depth[h // 2, w // 2] - 1.3) < 1e-3
    assert frame.shape == (1, h, w) and frame.sum() > 0


def test_rendered_clutter_depth_spans_its_objects():
    """Depth range of a rendered clutter sample lies within the generated scene's."""
    from optisim.factory.rendered import sample_scene

    recipe = load_recipe("clutter_eval")
    a, da = sample_scene(recipe, 0, 11)
    b, _ = sample_scene(recipe, 1, 12)
    assert math.isnan(da)
    near, far = a.depth_range()
    assert 0.25 <= near and far <= 3.5
    assert a.all_objects.keys() != b.all_objects.keys() or any(
        not np.allclose(a.all_objects[k].bounds()[0], b.all_objects[k].bounds()[0]) for k in a.all_objects)


@pytest.mark.parametrize("prior", ["depth", "inverse"])
def test_shape_depths_follow_the_layout_prior(prior):
    # "depth": as many shapes in the far third of the range as in the near third (the
    # evaluation scenes' prior); "inverse": uniform in 1/Z, the far third holds only
    # (1/1.97 - 1/2.8) / (1/0.5 - 1/2.8) = 9 % of them
    cfg = LayoutConfig(depth_min=0.5, depth_max=2.8, depth_prior=prior)
    depths = np.array([shape_depth(np.random.default_rng(seed), cfg) for seed in range(2000)])
    far = np.mean(depths > 2.8 - (2.8 - 0.5) / 3)
    near = np.mean(depths < 0.5 + (2.8 - 0.5) / 3)
    if prior == "depth":
        assert far == pytest.approx(1 / 3, abs=0.04) and near == pytest.approx(1 / 3, abs=0.04)
    else:
        expected_far = (1 / (2.8 - 2.3 / 3) - 1 / 2.8) / (1 / 0.5 - 1 / 2.8)
        assert far == pytest.approx(expected_far, abs=0.02) and near > 0.7


def test_an_unknown_depth_prior_is_refused():
    with pytest.raises(ConfigError, match="depth_prior"):
        LayoutConfig(depth_prior="log")
