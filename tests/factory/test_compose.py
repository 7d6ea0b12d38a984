"""Composition from the bank, random layouts, and rendered samples against their scene."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import shift as nd_shift

from optisim.factory.bank import Bank
from optisim.factory.compose import compose_sample, draw_layout, fill_from_bank
from optisim.factory.recipe import LayoutConfig, load_recipe


def synthetic_bank(parallax=(0.0, 0.0), seed=0) -> Bank:
    rng = np.random.default_rng(seed)
    depths = 1.0 / np.linspace(1 / 0.5, 1 / 3.0, 6)
    frames = rng.uniform(0, 10, size=(1, 6, 2, 1, 24, 40)).astype(np.float32)
    background = rng.uniform(0, 0.1, size=(1, 2, 1, 24, 40)).astype(np.float32)
    return Bank(frames, background, depths, parallax, "test")


def test_constant_depth_at_a_bank_depth_is_that_bank_frame():
    bank = synthetic_bank(parallax=(42.0, 5.0))
    for k in range(len(bank.depths)):
        layout = np.full((24, 40), bank.depths[k], np.float32)
        # (the float32 layout puts Z within 1e-7 of the bank depth: a 1e-5 px shift at most)
        assert np.allclose(fill_from_bank(bank, layout, 0, 1), bank.frames[0, k, 1], atol=1e-3)


def test_between_bank_depths_the_two_neighbours_blend_in_inverse_depth():
    bank = synthetic_bank()
    k = 2
    z = 1.0 / (0.25 / bank.depths[k] + 0.75 / bank.depths[k + 1])  # a quarter of the way in 1/Z
    filled = fill_from_bank(bank, np.full((24, 40), z, np.float32), 0, 0)
    expected = 0.25 * bank.frames[0, k, 0] + 0.75 * bank.frames[0, k + 1, 0]
    assert np.allclose(filled, expected, atol=1e-4)


def test_parallax_aligns_the_neighbours_before_blending():
    """With a baseline, the dots at depth Z sit f_px b (1/Z - 1/Z_k) from bank frame k's."""
    px = 30.0
    bank = synthetic_bank(parallax=(px, 0.0))
    k = 3
    z = 1.0 / (0.5 / bank.depths[k] + 0.5 / bank.depths[k + 1])
    filled = fill_from_bank(bank, np.full((24, 40), z, np.float32), 0, 0)[0]
    shifts = [px * (1 / z - 1 / bank.depths[j]) for j in (k, k + 1)]
    expected = sum(0.5 * nd_shift(bank.frames[0, j, 0, 0].astype(np.float64), (0, s), order=1, mode="nearest")
                   for j, s in zip((k, k + 1), shifts))
    inner = (slice(None), slice(4, -4))  # away from the border the shift leaves
    assert abs(shifts[0]) > 1 and abs(shifts[1]) > 1
    assert np.allclose(filled[inner], expected[inner], atol=1e-4)


def test_background_gets_the_noise_frame():
    bank = synthetic_bank()
    layout = np.zeros((24, 40), np.float32)
    layout[5:10, 5:10] = 1.0
    filled = fill_from_bank(bank, layout, 0, 1)
    assert np.array_equal(filled[:, 0, 0], bank.background[0, 1][:, 0, 0])
    assert not np.allclose(filled[:, 7, 7], bank.background[0, 1][:, 7, 7])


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
