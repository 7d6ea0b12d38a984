"""Differentiable image formation: the torch PSF is the analytic PSF, gradients are
right, the expected counts follow the emulator, and symmetric masks confuse front and back."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optisim.apertures import load_aperture
from optisim.config import CameraConfig
from optisim.design import differentiable as diff
from optisim.design.symmetry import mirrored_depth, tells_front_from_back
from optisim.render.psf import PSFSpec, analytic_psf

CAMERA = CameraConfig.preset("small", focus_distance=0.5).with_mask_diameter(9e-3)


@pytest.mark.parametrize("name", ["w", "zhou1"])
def test_torch_psf_equals_the_numpy_analytic_psf(name):
    mask = load_aperture(name).raster(104)
    depths = [0.3, 0.45, 0.7, 1.2, 2.5]  # both sides of focus
    model = diff.PSFModel.build(CAMERA, depths, 33, 104)
    ours = diff.psf(torch.from_numpy(mask), model).numpy()
    for psf, z in zip(ours, depths):
        ref = analytic_psf(mask, PSFSpec(CAMERA, size=33), z)
        assert np.abs(psf - ref).max() < 1e-6 * ref.max()  # float32 round-off of the reference


def test_torch_psf_without_diffraction_is_the_scaled_mask():
    mask = load_aperture("w").raster(104)
    model = diff.PSFModel.build(CAMERA, [1.0], 33, 104, diffraction=False)
    ref = analytic_psf(mask, PSFSpec(CAMERA, size=33, diffraction=False), 1.0)
    assert np.allclose(diff.psf(torch.from_numpy(mask), model).numpy()[0], ref, atol=1e-7)


def _small_problem():
    """Two walls' sharp frames and a batch of two layouts (a far wall with a near square, and
    the square alone) in a 20 x 20 window with room for the parallax and half a PSF."""
    from optisim.design.layouts import Window, layout_stack
    from optisim.factory.compose import Layer

    rng = np.random.default_rng(0)
    grid, sub, size = 6, 3, 11
    depths = np.array([0.8, 1.6])
    model = diff.PSFModel.build(CAMERA, depths, size, grid * sub)
    window = Window(y=6, x=9, height=20, width=20, room_y=0, room_x=3, margin=6)
    frame = (32, 38)
    sharp = torch.from_numpy(rng.uniform(0.0, 1.0, (2, 3, 32, 38)) ** 8)  # dots: K depths x T frames
    square = np.zeros(frame, bool)
    square[12:24, 14:26] = True
    wall = Layer(np.ones(frame, bool), np.full(frame, 1.5))  # between the two depths: a parallax shift
    near = Layer(square, np.full(frame, 0.8))
    stack = layout_stack([[wall, near], [near]], frame, window, depths, (40.0, 0.0), rng)
    logits = torch.from_numpy(rng.normal(0, 1, (grid, grid)))
    return model, sharp, stack, window, logits, sub


def _frames(z, model, sharp, stack, window, sub, config):
    from optisim.design.layouts import image_layouts

    mask = torch.sigmoid(z).repeat_interleave(sub, 0).repeat_interleave(sub, 1)
    psfs = diff.psf(mask, model)
    m = window.margin
    walls = diff.wall_event_frames(mask, model, sharp, config, 1, psfs)[:, m:-m, m:-m]
    return image_layouts(walls, psfs, stack, window, 2, 1)


def assert_gradients_agree(loss, logits, eps, rel, floor):
    x = logits.clone().requires_grad_(True)
    loss(x).backward()
    grad = x.grad.numpy()
    assert np.abs(grad).max() > 0  # the loss does depend on the mask
    for i, j in [(0, 0), (2, 3), (5, 1), (3, 3)]:
        plus, minus = logits.clone(), logits.clone()
        plus[i, j] += eps
        minus[i, j] -= eps
        numeric = (loss(plus) - loss(minus)).item() / (2 * eps)
        assert abs(numeric - grad[i, j]) <= rel * max(abs(numeric), floor), (i, j, numeric, grad[i, j])


@pytest.mark.parametrize("diffraction", [True, False])
def test_the_psf_model_moves_whole_to_a_device(diffraction):
    # the design's path onto CUDA, which this machine does not have: on torch's meta
    # device every tensor of the model is there and the walls' event frames form there
    import dataclasses

    from optisim.events import EmulatorConfig

    model = diff.PSFModel.build(CAMERA, [0.5, 2.0], 33, 26, diffraction=diffraction).to("meta")

    def tensors(obj):
        for field in dataclasses.fields(obj):
            value = getattr(obj, field.name)
            for item in value if isinstance(value, tuple) else (value,):
                if isinstance(item, torch.Tensor):
                    yield item
                elif dataclasses.is_dataclass(item):
                    yield from tensors(item)

    found = list(tensors(model))
    assert len(found) == (2 + 4 * 2 if diffraction else 2) and all(t.device.type == "meta" for t in found)
    mask = torch.ones(26, 26, device="meta")
    sharp = torch.ones(2, 3, 40, 40, device="meta")
    frames = diff.wall_event_frames(mask, model, sharp, EmulatorConfig.preset("default"), 2)
    assert frames.device.type == "meta" and tuple(frames.shape) == (2, 20, 20)


def test_gradients_of_the_image_formation_agree_with_finite_differences():
    """Mask logits -> PSF -> coded walls -> expected counts and blurred coverage -> the
    layouts' frames, float64 throughout."""
    from optisim.events import EmulatorConfig

    model, sharp, stack, window, logits, sub = _small_problem()
    readout = torch.from_numpy(np.random.default_rng(1).normal(0, 1, (2, 1, 20, 20)))
    config = EmulatorConfig.preset("default")

    def loss(z: torch.Tensor) -> torch.Tensor:
        return (_frames(z, model, sharp, stack, window, sub, config) * readout).sum()

    assert_gradients_agree(loss, logits, eps=1e-6, rel=1e-6, floor=1e-3)


def test_gradients_through_the_network_to_the_depth_loss_agree_with_finite_differences(monkeypatch):
    """The whole graph: ... -> DepthNet -> masked L1, in float64 (the network casts its
    output to float32 for mixed precision: kept in float64 here, or the differences drown)."""
    from optisim.events import EmulatorConfig
    from optisim.train.config import ModelConfig
    from optisim.train.model import DepthNet

    monkeypatch.setattr(torch.Tensor, "float", lambda self: self)
    torch.manual_seed(0)
    model, sharp, stack, window, logits, sub = _small_problem()
    net = DepthNet(ModelConfig(widths=(4, 8))).double()
    config = EmulatorConfig.preset("default")
    target = stack.depth[:, None].double()

    def loss(z: torch.Tensor) -> torch.Tensor:
        return diff.masked_l1(net(_frames(z, model, sharp, stack, window, sub, config)).double(), target)

    assert_gradients_agree(loss, logits, eps=1e-6, rel=1e-4, floor=1e-4)


def test_expected_counts_of_a_log_step_are_its_contrast_over_the_threshold():
    from optisim.events import EmulatorConfig

    config = EmulatorConfig.preset("clean")
    frames = torch.tensor([[[1.0]], [[np.e]], [[1.0]]], dtype=torch.float64)  # up one unit of log, then down
    assert diff.expected_counts(frames, config).item() == pytest.approx(2 / config.threshold_on, rel=1e-6)


@pytest.mark.parametrize("name", ["open", "levin", "w", "zhou1"])
def test_a_centrosymmetric_mask_cannot_tell_front_from_back_focus(name):
    """PSF at Z1 < Z_f against the PSF at the depth beyond focus with the same blur."""
    mask = load_aperture(name).raster(256)
    spec = PSFSpec(CameraConfig.preset("full", focus_distance=0.5).with_mask_diameter(9e-3), size=65)
    z1 = 0.4
    z2 = mirrored_depth(z1, 0.5)
    assert z2 > 0.5
    front, back = analytic_psf(mask, spec, z1), analytic_psf(mask, spec, z2)
    difference = np.abs(front - back).sum()  # of 2 for disjoint PSFs
    assert np.abs(front - back[::-1, ::-1]).sum() < 0.02  # in front of focus: the rotated image
    if name in ("open", "levin"):
        assert not tells_front_from_back(mask) and difference < 0.02
    else:
        assert tells_front_from_back(mask) and difference > 0.3


@pytest.mark.slow
def test_expected_counts_follow_the_emulator_on_rendered_walls():
    """Sharp walls rendered by Mitsuba, coded by the W, emulated (default sensor) vs expected."""
    from optisim.design.optimise import DesignSettings, sharp_walls, surrogate_agreement, wall_recipe

    recipe = wall_recipe(DesignSettings(depth_count=2, phases=1, sharp_spp=4), "w")
    sharp, depths, times = sharp_walls(recipe, with_times=True)
    agreement = surrogate_agreement(recipe, "w", sharp, depths, times)
    assert agreement["pearson_pixel"] > 0.95
    assert 0.9 < agreement["total_ratio"] < 1.4  # the thresholds drop ~20 %, most on dim walls (README)
    ratios = agreement["depth_ratios"]  # the total's ratio is their average weighted by the emulated events
    assert len(ratios) == len(depths) and min(ratios) <= agreement["total_ratio"] <= max(ratios)


def test_coded_walls_are_formed_as_the_bank_forms_them():
    """Sharp walls on k x k sub-pixels, convolved at their pitch, averaged back to pixels:
    the bank's convolution renderer, not a whole-pixel image convolved with the
    pixel-integrated PSF (each dot integrated over a pixel twice)."""
    from optisim.factory.bank import coded_image
    from optisim.render.layered import binned, widened

    k, depth, size = 2, 2.5, 41
    fine = widened(CAMERA, 0, k)
    mask = load_aperture("w").raster(104)
    sharp = np.zeros((1, 2, 2 * 36, 2 * 36))
    sharp[0, 0, 23, 30] = sharp[0, 0, 50, 47] = 1.0  # dots on sub-pixels
    sharp[0, 1, 24, 31] = sharp[0, 1, 51, 46] = 1.0  # the next frame: moved by a sub-pixel
    model = diff.PSFModel.build(fine, [depth], size, 104)
    ours = diff.coded_walls(torch.from_numpy(mask), model, torch.from_numpy(sharp), k)[0].numpy()
    fraction = float(mask.mean() / diff._disc_fraction(104))
    psf = analytic_psf(mask, PSFSpec(fine, size=size), depth)
    bank = np.stack([binned(coded_image(f, psf, fraction), k) for f in sharp[0]])
    assert ours.shape == (2, 36, 36)
    assert np.abs(ours - bank).max() < 1e-5 * bank.max()
    whole = np.stack([coded_image(binned(f, k), analytic_psf(mask, PSFSpec(CAMERA, size=21), depth), fraction)
                      for f in sharp[0]])
    assert np.isclose(whole.sum(), bank.sum(), rtol=1e-3)  # the same light ...
    assert np.abs(whole - bank).max() > 0.05 * bank.max()  # ... spread over a wider footprint


def test_same_convolution_is_scipys_linear_convolution_cropped_to_the_image():
    from scipy.signal import convolve2d

    rng = np.random.default_rng(3)
    images, psfs = rng.random((3, 2, 23, 31)), rng.random((3, 9, 9))  # odd sides, not of small primes
    by_depth = diff.same_convolution(torch.from_numpy(images), torch.from_numpy(psfs)).numpy()
    which = np.array([2, 0, 2, 1])
    singles = rng.random((4, 23, 31))
    by_index = diff.same_convolution(torch.from_numpy(singles), torch.from_numpy(psfs), torch.from_numpy(which)).numpy()
    for k in range(3):
        for t in range(2):
            assert np.allclose(by_depth[k, t], convolve2d(images[k, t], psfs[k], mode="same"), atol=1e-10)
    for i, k in enumerate(which):
        assert np.allclose(by_index[i], convolve2d(singles[i], psfs[k], mode="same"), atol=1e-10)


def test_torch_discriminability_is_levins_kl_of_the_criteria():
    from optisim.design import criteria

    mask = load_aperture("levin").raster(104)
    depths = [1.2, 1.4, 2.5, 2.7]
    model = diff.PSFModel.build(CAMERA, depths, 33, 104)
    psfs = diff.psf(torch.from_numpy(mask), model)
    ours = diff.discriminability(psfs, 0.01).numpy()
    ref = [criteria.discriminability(a, b, 0.01) for a, b in zip(psfs[:-1].numpy(), psfs[1:].numpy())]
    assert np.allclose(ours, ref, rtol=1e-9)
    assert ours[2] < ours[0]  # two far depths 0.2 m apart are harder to tell than two near ones


def test_the_depth_bound_is_a_cramer_rao_bound_that_converges_as_the_pairs_close():
    """J ~ F dZ^2 for close depths, so dZ / sqrt(J) tends to 1 / sqrt(F), whatever dZ; and
    it grows with depth, where the blur changes more slowly per metre."""
    mask = torch.from_numpy(load_aperture("w").raster(104))
    bounds = {}
    for z in (1.0, 2.0):
        for dz in (0.02, 0.01):
            model = diff.PSFModel.build(CAMERA, [z, z + dz], 33, 104)
            gap = torch.tensor([dz], dtype=torch.float64)
            bounds[z, dz] = float(diff.depth_bound(diff.psf(mask, model), gap, 0.01))
    for z in (1.0, 2.0):
        assert bounds[z, 0.01] == pytest.approx(bounds[z, 0.02], rel=0.03)
    assert bounds[2.0, 0.01] > 2 * bounds[1.0, 0.01]


def test_gradients_of_the_depth_bound_agree_with_finite_differences():
    model, *_ , logits, sub = _small_problem()
    gaps = torch.tensor([0.8], dtype=torch.float64)

    def loss(z: torch.Tensor) -> torch.Tensor:
        mask = torch.sigmoid(z).repeat_interleave(sub, 0).repeat_interleave(sub, 1)
        return diff.depth_bound(diff.psf(mask, model), gaps, 0.01)

    assert_gradients_agree(loss, logits, eps=1e-6, rel=1e-5, floor=1e-4)
