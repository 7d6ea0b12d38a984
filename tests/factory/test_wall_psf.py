"""The training bank's wall PSF is the wave PSF, on a patch holding its light."""

from __future__ import annotations

import numpy as np
import pytest

from optisim.apertures import load_aperture
from optisim.factory import bank
from optisim.factory.recipe import load_recipe
from optisim.render.psf import PSF_MODEL, PSFSpec, aperture_raster, patch_size, wave_psf_of
from optisim.render.sensor import MaskMount


@pytest.mark.parametrize("name, depth", [("w", 0.6), ("w", 2.5), ("pinhole", 0.5), ("levin", 1.5)])
def test_wall_psf_is_the_wave_psf_and_its_patch_holds_the_light(name, depth):
    recipe = load_recipe("quick")
    camera = bank.camera_for(recipe)
    aperture = load_aperture(name)
    psf = bank.wall_psf(name, aperture.sha256, camera, depth, MaskMount())
    size = psf.shape[0]
    assert size == patch_size(camera, aperture, depth) and size % 2 == 1
    spec = PSFSpec(camera, size=size)
    out = wave_psf_of(aperture_raster(aperture, spec, [depth]), spec, depth)
    assert np.array_equal(psf, out.psf)
    assert out.captured >= 0.97, out.captured  # the blur and the strokes' lobes are inside


def test_bank_key_depends_on_the_psf_model():
    deps = bank.bank_dependencies(load_recipe("quick"))
    assert deps["psf_model"] == PSF_MODEL


@pytest.mark.parametrize("name, depth", [("w", 0.3), ("w", 1.0), ("w", 2.2), ("zhou1", 1.5)])
def test_the_rendered_layers_take_the_banks_psf(name, depth):
    """The same PSF in every path: a layer of the rendered path's layered renderer, at the
    sub-pixels' pitch, is blurred by the PSF the bank's walls get at that depth, within
    1e-3 in total variation (the patches' sizes differ by a few pixels: 2e-4 to 5e-4). On the 256-cell
    raster the renderer once used for every layer, the W's PSF was 4e-3 off and 1-1.7 %
    narrower."""
    from optisim.optics import wave
    from optisim.render import layered

    recipe = load_recipe("box_obstacle_eval")
    camera = layered.widened(bank.camera_for(recipe), 0, recipe.render.supersample)
    aperture = load_aperture(name)
    mask = aperture.raster(recipe.render.mask_resolution)
    width = layered.layer_width(camera, recipe.render.layer_step)
    index = int(np.floor(1.0 / depth / width))
    stroke = wave.mean_stroke_width(mask, camera.lens.mask_diameter)

    def distance(psf):
        want = bank.wall_psf(name, aperture.sha256, camera, layered.layer_depth(index, width), MaskMount())
        n = max(psf.shape[0], want.shape[0])
        a, b = (np.pad(p, (n - p.shape[0]) // 2) for p in (psf, want))
        return 0.5 * float(np.abs(a - b).sum())

    assert distance(layered.layer_psf(mask, aperture.sha256, camera, index, width, stroke, aperture)) < 1e-3
    if name == "w":
        assert distance(layered.layer_psf(mask, "raster", camera, index, width, stroke)) > 2e-3
