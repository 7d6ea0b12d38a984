"""The layered renderer against the traced reference and against physics.

Reference images come from Mitsuba's particle tracer through the coded-aperture sensor
(diffraction off, as that path has none), at 2048 light paths per pixel on a tiny
64 x 48 camera whose projector lights only a little more than the view (so the paths
land in it). What each tolerance allows for is measured and stated beside it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import assert_one_line_error
from optisim.apertures import load_aperture
from optisim.config import CameraConfig, SensorConfig
from optisim.errors import ConfigError
from optisim.motion import Rig
from optisim.render.frame import RenderConfig, scene_renderer
from optisim.render.layered import (blur_px, blurred, composite_layers, grain, layer_depth, layer_indices, layer_width,
                                    margin_px, open_fraction)
from optisim.render.projector import ProjectorConfig
from optisim.render.psf import PSFSpec, analytic_psf
from optisim.render.scene import scene_from_dict
from optisim.render.sensor import MaskMount
from optisim.render.variant import use_variant

mi = pytest.importorskip("mitsuba")
W = load_aperture("w")
MASK = W.raster(256)
TINY = CameraConfig(sensor=SensorConfig(64, 48, 19.44e-6)).with_mask_diameter(W.frame_diameter_mm * 1e-3)
NARROW = ProjectorConfig(field_of_view=(8.0, 6.0))  # the tiny camera sees 4.3 x 3.2 degrees
ON_AXIS = Rig(baseline=(0.0, 0.0, 0.0))
TRACED = RenderConfig(renderer="traced", spp=2048, seed=1)
LAYERED = RenderConfig(sharp_spp=256, diffraction=False, seed=1)


@pytest.fixture(scope="module", autouse=True)
def llvm():
    use_variant("llvm")


def scene(objects: dict):
    return scene_from_dict({"objects": objects})


def wall(distance: float) -> dict:
    return {"type": "plane", "distance": distance, "size": [6.0, 6.0], "albedo": 1.0}


def render(objects: dict, config: RenderConfig, camera=TINY, projector=NARROW, texture=None, mask=MASK):
    return scene_renderer(scene(objects), camera, mask, projector, config, ON_AXIS, texture=texture).render()


def relative_l2(image: np.ndarray, reference: np.ndarray) -> float:
    return float(np.linalg.norm(image - reference) / np.linalg.norm(reference))


@pytest.fixture(scope="module")
def wall_pair():
    objects = {"wall": wall(1.0)}
    return render(objects, LAYERED), render(objects, TRACED)


def test_a_wall_is_the_traced_image(wall_pair):
    """Fronto-parallel wall at 1 m: the same image as the traced reference, the same light.

    Measured: relative L2 difference 0.058 (the traced reference's own grain is 0.013,
    the layered one's 0.008; the rest is the 0.4 px layer step and the half-pixel
    position quantisation of the sub-pixel sharp image); total light within 0.1 %.
    """
    layered, traced = wall_pair
    assert relative_l2(layered, traced) < 0.08
    assert layered.sum() == pytest.approx(traced.sum(), rel=0.01)


def test_the_layered_image_needs_its_sub_pixels(wall_pair):
    """Without supersampling the sharp image's own pixel integration blurs every dot by
    one pixel more than the optics: the difference grows fourfold (measured 0.25)."""
    _, traced = wall_pair
    coarse = render({"wall": wall(1.0)}, RenderConfig(sharp_spp=256, diffraction=False, seed=1, supersample=1))
    assert relative_l2(coarse, traced) > 0.15


def test_an_occluder_spills_over_the_wall_behind_as_traced():
    """A 2 cm card at 1.2 m in front of a wall at 3 m (blur 8.9 px and 12.7 px): the
    light over the card's silhouette band (where its blur spills over the wall and the
    wall's light is partly cut off) and inside its silhouette match the reference.

    Measured: band light 2.2 % below the reference (the pinhole view does not see the
    strip of wall that the aperture's rim sees around the card), inside 0.3 %, whole
    image relative L2 0.074, total light 1.3 % below.
    """
    objects = {"wall": wall(3.0), "card": {"type": "box", "distance": 1.2, "size": [0.02, 0.4, 0.01],
                                           "albedo": 1.0}}
    layered, traced = render(objects, LAYERED), render(objects, TRACED)
    depth = scene_renderer(scene(objects), TINY, MASK, NARROW, LAYERED, ON_AXIS).depth()
    card = np.nonzero((depth[24] > 0) & (depth[24] < 2.0))[0]
    left, right = card[0], card[-1] + 1
    assert 10 <= right - left <= 18  # 2 cm at 1.2 m is 14 px
    spill = int(np.ceil(abs(blur_px(TINY, 1.2)) / 2))
    inside = slice(left + spill, right - spill)
    bands = np.r_[left - spill:left + spill, right - spill:right + spill]
    assert layered[:, bands].sum() == pytest.approx(traced[:, bands].sum(), rel=0.04)
    assert layered[:, inside].sum() == pytest.approx(traced[:, inside].sum(), rel=0.02)
    assert relative_l2(layered, traced) < 0.12
    assert layered.sum() == pytest.approx(traced.sum(), rel=0.02)


def test_border_pixels_get_full_light():
    """A uniformly lit white wall images uniformly up to the corner pixels: light from
    beyond the border arrives through the margin (a zero-padded convolution would leave
    the corners at a quarter of the centre). Measured: corners 0.983-1.003 of the centre,
    first row and column 0.997 and 0.994."""
    flood = np.ones((64, 64), np.float32)
    image = render({"wall": wall(2.0)}, RenderConfig(sharp_spp=1024, seed=1), texture=flood)
    centre = image[16:32, 24:40].mean()
    for corner in (image[:2, :2], image[:2, -2:], image[-2:, :2], image[-2:, -2:]):
        assert corner.mean() == pytest.approx(centre, rel=0.03)
    assert image[0].mean() == pytest.approx(centre, rel=0.02)
    assert image[:, 0].mean() == pytest.approx(centre, rel=0.02)


def test_the_light_is_scaled_by_the_apertures_exact_open_fraction():
    """Given the aperture, a uniformly lit wall is as bright as its exact open area lets
    through (what the bank scales its walls by), not the 256-cell raster's share (Zhou1:
    0.42941 against 0.42915). Same seed, so the sharp images are the same."""
    zhou1 = load_aperture("zhou1")
    mask = zhou1.raster(256)
    camera = TINY.with_mask_diameter(zhou1.frame_diameter_mm * 1e-3)
    flood = np.ones((64, 64), np.float32)
    config = RenderConfig(sharp_spp=64, seed=1)
    walls = scene({"wall": wall(2.0)})
    exact, rastered = (scene_renderer(walls, camera, mask, NARROW, config, ON_AXIS, texture=flood,
                                      aperture=aperture).render() for aperture in (zhou1, None))
    centre = (slice(16, 32), slice(24, 40))
    ratio = exact[centre].mean() / rastered[centre].mean()
    assert ratio == pytest.approx(zhou1.open_fraction / open_fraction(mask), rel=2e-5)
    assert abs(ratio - 1) > 4e-4  # the two areas differ by more than the tolerance


def total_variation(a: np.ndarray, b: np.ndarray) -> float:
    return float(0.5 * np.abs(a / a.sum() - b / b.sum()).sum())


@pytest.mark.parametrize(("aperture", "depth"), [("w", 0.35), ("w", 1.5), ("pinhole", 2.0)])
def test_a_single_dot_images_as_the_analytic_psf(aperture, depth):
    """One dot on the axis, on a wall at depth Z: the layered render is analytic_psf at Z
    on the sensor's pixels, the wave PSF every path uses (the pinhole's diffraction, the
    W flipped in front of focus). Rendered on 3 x 3 sub-pixels (odd, so the axis is a
    sub-pixel centre) and integrated over each pixel, it is the same PSF. Measured total
    variation 0.011 and 0.016 (W), 0.005 (pinhole)."""
    ap = load_aperture(aperture)
    camera = CameraConfig(sensor=SensorConfig(65, 65, 19.44e-6)).with_mask_diameter(ap.frame_diameter_mm * 1e-3)
    mask = ap.raster(256)
    projector = ProjectorConfig(field_of_view=(8.0, 8.0), dot_size=0.0002)
    w, h = projector.texture_size
    texture = np.zeros((h, w), np.float32)
    texture[h // 2 - 1:h // 2 + 1, w // 2 - 1:w // 2 + 1] = 1.0  # one tiny dot (0.1 px) on the axis
    config = RenderConfig(sharp_spp=64, seed=1, supersample=3)
    image = render({"wall": wall(depth)}, config, camera, projector, texture, mask)
    tv = total_variation(image, analytic_psf(mask, PSFSpec(camera, size=65), depth))
    assert tv < 0.04
    # and it tells a wrong PSF apart: the ray-optics one (pinhole), the unflipped one (W)
    wrong = analytic_psf(mask, PSFSpec(camera, size=65, diffraction=False), depth)
    if aperture == "w":
        wrong = wrong[::-1, ::-1]
    assert total_variation(image, wrong) > tv + 0.1


@pytest.mark.slow
def test_grain_is_below_target_and_far_below_the_traced_grain():
    """A wall at 1.5 m on the small camera, four seeds: relative grain of the layered
    frames (4 Sobol light paths per pixel) below the 3 % target and under a third of the
    traced renderer's at 64 paths per pixel (measured 0.44 % and 11.6 %; 2.2 % with 16
    of Mitsuba's particle-tracer paths per pixel in the layered frames)."""
    camera = CameraConfig.preset("small").with_mask_diameter(W.frame_diameter_mm * 1e-3)

    def frames(config: RenderConfig) -> list[np.ndarray]:
        return [scene_renderer(scene({"wall": wall(1.5)}), camera, MASK, ProjectorConfig(),
                               dataclasses.replace(config, seed=s), Rig()).render() for s in range(4)]

    layered = grain(frames(RenderConfig()))
    traced = grain(frames(RenderConfig(renderer="traced", spp=64)))
    assert layered < 0.03
    assert layered < traced / 3


def test_the_physical_mount_is_refused_in_one_line():
    config = RenderConfig(mount=MaskMount(mode="physical"))
    with pytest.raises(ConfigError, match="renderer = \"traced\"") as err:
        scene_renderer(scene({"wall": wall(1.0)}), TINY, MASK, NARROW, config, ON_AXIS)
    assert "\n" not in str(err.value)


def test_layers_are_finer_than_half_a_pixel_of_blur():
    """Neighbouring layers' blur diameters (Eq. 1) differ by the layer step, 0.4 px."""
    width = layer_width(TINY, 0.4)
    for k in (1, 10, 60):
        step = abs(blur_px(TINY, layer_depth(k, width)) - blur_px(TINY, layer_depth(k + 1, width)))
        assert step == pytest.approx(0.4, rel=1e-9)
    depth = np.array([[0.0, 1.0, layer_depth(7, width)]])
    assert layer_indices(depth, width).tolist() == [[-1, int(1.0 / width), 7]]
    # the margin holds half the largest blur between the near limit and infinity
    assert margin_px(TINY, 0.25, None) >= abs(blur_px(TINY, 0.25)) / 2


def test_composition_occludes_back_to_front():
    """Two layers with box PSFs: the near one's blurred coverage cuts the far one's light
    and its own blurred light spills over; an empty pixel neither lights nor covers."""
    sharp = np.ones((1, 9))
    layers = np.array([[0, 0, 0, 0, 1, 1, 1, 1, -1]])
    box = np.zeros((3, 3))
    box[1] = 1 / 3
    out = composite_layers(sharp * np.array([[1, 1, 1, 1, 2, 2, 2, 2, 0]]), layers, lambda k: box)
    # the far layer alone at column 2; at the silhouette (3, 4) each side's blur reaches
    # over the other and the far light is cut by the near layer's blurred coverage
    assert out[0, 2] == pytest.approx(1.0)
    assert out[0, 3] == pytest.approx((2 / 3) * (1 - 1 / 3) + 2 / 3)
    assert out[0, 4] == pytest.approx((1 / 3) * (1 - 2 / 3) + 4 / 3)
    assert out[0, 6] == pytest.approx(2.0)
    assert out[0, 8] == pytest.approx(2 / 3)
    # layers within the gap are one surface: each side's blur adds, nothing is cut
    seamless = composite_layers(sharp * np.array([[1, 1, 1, 1, 2, 2, 2, 2, 0]]), layers, lambda k: box, gap=1)
    assert seamless[0, 3] == pytest.approx(2 / 3 + 2 / 3)
    assert seamless[0, 4] == pytest.approx(1 / 3 + 4 / 3)


@pytest.mark.parametrize("shape", [(40, 70), (7, 90), (5, 6)])
def test_a_layer_is_blurred_as_a_direct_convolution_would(shape):
    """The cover and light of a layer, sharing the PSF's transform, are each the zero-padded
    convolution summed pixel by pixel (scipy.ndimage), for a box larger than the PSF, one
    thinner, and one smaller every way; a light's sum is kept where nothing leaves the box."""
    from scipy import ndimage

    rng = np.random.default_rng(3)
    psf = rng.random((11, 11))
    psf /= psf.sum()
    images = rng.random((2, *shape))
    out = blurred(images, psf)
    assert out.shape == images.shape
    for image, result in zip(images, out):
        assert np.allclose(result, ndimage.convolve(image, psf, mode="constant"), atol=1e-12)
    inner = np.zeros((30, 30))
    inner[10:20, 10:20] = rng.random((10, 10))
    assert blurred(inner[None], psf).sum() == pytest.approx(inner.sum(), rel=1e-12)


def test_a_surface_across_layers_has_no_seam():
    """A flood-lit wall at 1.27 m turned by 17 degrees about the vertical crosses from one
    depth layer into the next; it images as evenly as a smooth surface does (the profile across it
    within 1 % of a quadratic fit; measured 0.3 %): a layer does not cut the light of its
    neighbours on the same surface. Cutting it left a dark seam between the layers, 21 %
    deep here (and half a dot's light on a wall at 2.25 m under the servo's turn)."""
    flood = np.ones((64, 64), np.float32)
    walls = {"wall": {**wall(1.27), "normal": [0.3, 0.0, -1.0]}}
    depth = scene_renderer(scene(walls), TINY, MASK, NARROW, LAYERED, ON_AXIS).depth()
    crossed = np.unique(layer_indices(depth[12:36, 8:56], layer_width(TINY, LAYERED.layer_step)))
    assert len(crossed) >= 2
    image = render(walls, dataclasses.replace(LAYERED, sharp_spp=1024), texture=flood)
    profile = image[12:36, 8:56].mean(axis=0)
    x = np.arange(len(profile))
    fit = np.polyval(np.polyfit(x, profile, 2), x)
    assert np.abs(profile / fit - 1).max() < 0.01


def test_light_paths_go_only_to_dots_that_reach_the_view():
    """Tracing only the dots within reach of the view loses no light, also after a turn
    that brings dots from beyond the kept set into view (the set widens): the same light
    as with every dot traced (inter-reflections on, which a single wall does not have)."""
    from optisim.motion import Pose

    objects = {"wall": wall(1.5)}
    config = RenderConfig(sharp_spp=256, diffraction=False, seed=1)
    every = RenderConfig(sharp_spp=256, diffraction=False, seed=1, max_depth=3)  # keeps all dots
    projector = ProjectorConfig()
    few = scene_renderer(scene(objects), TINY, MASK, projector, config, ON_AXIS)
    assert few.restrict and 0 < few.dots.keep.sum() < 0.1 * few.dots.keep.size
    kept = few.dots.keep.sum()
    full = scene_renderer(scene(objects), TINY, MASK, projector, every, ON_AXIS)
    assert not full.restrict
    assert few.render().sum() == pytest.approx(full.render().sum(), rel=0.03)
    turn = Pose.from_axis_angle((0, 1, 0), 0.08, (0, 0, 0)).matrix  # 4.6 degrees: a view and more
    for renderer in (few, full):
        renderer.set_poses(turn, np.eye(4))
    assert few.render().sum() == pytest.approx(full.render().sum(), rel=0.03)
    assert few.dots.keep.sum() > kept


def test_the_cli_refuses_the_physical_mount_with_the_layered_renderer(cli, tmp_path):
    out = tmp_path / "frame.exr"
    result = cli("render", "wall", "--mount", "physical", "--out", out, "--variant", "llvm")
    assert_one_line_error(result, "render.mount.mode", "traced")
    assert not out.exists()


def test_a_rendered_dataset_refuses_the_physical_mount_before_any_work(cli, tmp_path):
    out = tmp_path / "set"
    result = cli("dataset", "build", "box_obstacle_eval", "--set", "render.mount.mode=physical", "--out", out)
    assert_one_line_error(result, "render.mount.mode", "traced")
    assert not out.exists()
