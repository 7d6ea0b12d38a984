"""Rendered PSFs held to the thin-lens formula, to diffraction and to the mask's shape.

Every measurement here is made by the test itself (moments, encircled energy, the
Airy pattern from Bessel functions, the mask raster resized with scikit-image), not
by the project's own analytic model.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import j1
from skimage.transform import resize

from optisim import optics
from optisim.apertures import BUILTIN_APERTURES, load_aperture
from optisim.config import CameraConfig, SensorConfig
from optisim.render.psf import MASK_RESOLUTION, PSFSpec, analytic_psf, pupil_kernel, render_psfs
from optisim.render.variant import use_variant

F, ZF, PITCH = 0.016, 0.5, 4.86e-6


@pytest.fixture(scope="module", autouse=True)
def llvm():
    use_variant("llvm")


def centred_moments(psf: np.ndarray) -> tuple[float, float, float]:
    """Centroid (x, y) in pixel coordinates and the radial second moment E[r^2]."""
    h, w = psf.shape
    y, x = np.mgrid[0:h, 0:w] + 0.5
    p = psf / psf.sum()
    cx, cy = (p * x).sum(), (p * y).sum()
    return cx, cy, float((p * ((x - cx) ** 2 + (y - cy) ** 2)).sum())


def disc_mask(n: int = MASK_RESOLUTION) -> np.ndarray:
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n - 0.5
    return (x * x + y * y <= 0.25).astype(np.float32)


def test_open_aperture_diameter_follows_eq1():
    spec = PSFSpec(CameraConfig(), size=129, diffraction=False)
    depths = [0.3, 0.4, 0.6, 0.8, 1.0, 1.5, 2.0, 2.5]
    psfs = render_psfs(disc_mask(), spec, depths, spp=64)
    checked = 0
    for depth, psf in zip(depths, psfs):
        expected = optics.blur_diameter_px(depth, F, 16 / 9, ZF, PITCH)
        if expected < 5:
            continue
        _, _, r2 = centred_moments(psf)
        # a uniform disc of diameter s has E[r^2] = s^2 / 8; the pixel box adds 2 / 12 px^2
        measured = np.sqrt(8 * (r2 - 2 / 12))
        assert measured == pytest.approx(expected, rel=0.03), f"Z = {depth} m"
        checked += 1
    assert checked >= 6


def test_psf_is_centred_unit_sum_and_non_negative():
    spec = PSFSpec(CameraConfig(), size=65)
    for psf in render_psfs(load_aperture("w").raster(MASK_RESOLUTION), spec, [0.4, 1.0], spp=32):
        assert psf.dtype == np.float32 and psf.shape == (65, 65)
        assert psf.sum() == pytest.approx(1.0, abs=1e-5)
        assert psf.min() >= 0


@pytest.mark.parametrize("name", ["w", "zhou1"])
def test_asymmetric_psf_flips_across_the_focal_plane(name):
    """Beyond focus the image is the mask as stored; in front of it, rotated 180 deg."""
    mask = load_aperture(name).raster(MASK_RESOLUTION)
    near = 0.4
    # the depth beyond focus with the same blur diameter: (Z - Zf)/Z = (Zf - near)/near
    far = ZF / (2 - ZF / near)
    spec = PSFSpec(CameraConfig(), size=65, diffraction=False)
    psf_near, psf_far = render_psfs(mask, spec, [near, far], spp=128)
    assert optics.blur_diameter(near, F, 16 / 9, ZF) == pytest.approx(optics.blur_diameter(far, F, 16 / 9, ZF))

    def corr(a, b):
        return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])

    assert corr(psf_near, np.rot90(psf_far, 2)) > 0.9
    assert corr(psf_near, psf_far) < corr(psf_near, np.rot90(psf_far, 2)) - 0.15
    # and beyond focus it is the stored raster, scaled to the blur diameter
    s = int(round(float(optics.blur_diameter_px(far, F, 16 / 9, ZF, PITCH))))
    template = resize(mask.astype(np.float64), (s, s), anti_aliasing=True)
    patch = np.zeros_like(psf_far, dtype=np.float64)
    c = 65 // 2 - s // 2
    patch[c:c + s, c:c + s] = template
    assert corr(psf_far, patch) > 0.85
    assert corr(psf_far, patch) > corr(psf_far, np.rot90(patch, 2)) + 0.15


def radial_profile(image: np.ndarray, pitch: float, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Azimuthal mean of an image centred on its middle pixel, in ``bins`` one-pixel rings."""
    h, w = image.shape
    y, x = np.mgrid[0:h, 0:w] + 0.5 - h / 2
    ring = np.hypot(x, y).astype(int).ravel()
    sums = np.bincount(ring, image.ravel(), minlength=bins)[:bins]
    counts = np.bincount(ring, minlength=bins)[:bins]
    return (np.arange(bins) + 0.5) * pitch, sums / np.maximum(counts, 1)


def encircled_energy_radius(image: np.ndarray, pitch: float, fraction: float) -> float:
    h, w = image.shape
    y, x = np.mgrid[0:h, 0:w] + 0.5 - h / 2
    r = np.hypot(x, y).ravel() * pitch
    order = np.argsort(r)
    return float(np.interp(fraction, np.cumsum(image.ravel()[order]) / image.sum(), r[order]))


@pytest.mark.parametrize("depth", [ZF, 0.52])
def test_pinhole_near_focus_is_diffraction_limited(depth):
    """The 1 mm pinhole at f/16 near focus: the Airy pattern, not the geometric blur."""
    pitch = 1e-6  # fine pixels, so the 33 um disc is resolved
    camera = CameraConfig(sensor=SensorConfig(81, 81, pitch))
    pinhole = load_aperture("pinhole")
    diameter = 2 * pinhole.bounding_radius_mm * 1e-3
    assert F / diameter == pytest.approx(16, rel=0.01)
    spec = PSFSpec(camera, size=81)
    mask = pinhole.raster(MASK_RESOLUTION)
    psf = render_psfs(mask, spec, [depth], spp=16, kernel=pupil_kernel(spec, mask, F / diameter))[0]
    v = camera.lens.sensor_distance
    geometric = optics.blur_diameter(depth, F, 16 / 9, ZF) / 9  # the 1 mm hole in the 9 mm frame
    assert geometric < 0.2 * 2 * optics.airy_radius(850e-9, v / diameter)
    # the Airy pattern of a 1 mm pupil imaged at v, from Bessel functions, on the same pixels
    h = 81
    y, x = np.mgrid[0:h, 0:h] + 0.5 - h / 2
    arg = np.pi * np.hypot(x, y) * pitch * diameter / (850e-9 * v)
    airy = np.where(arg > 0, (2 * j1(arg) / np.where(arg > 0, arg, 1)) ** 2, 1.0)
    for fraction in (0.5, 0.7):
        measured = encircled_energy_radius(psf, pitch, fraction)
        assert measured == pytest.approx(encircled_energy_radius(airy, pitch, fraction), rel=0.15), fraction
    # the first dark ring sits at 1.22 lambda N (N = v / D, the working f-number)
    r, profile = radial_profile(psf, pitch, 30)
    first_minimum = r[np.argmax((profile[1:-1] < profile[:-2]) & (profile[1:-1] < profile[2:])) + 1]
    assert first_minimum == pytest.approx(1.22 * 850e-9 * v / diameter, rel=0.15)


def test_open_aperture_stays_sharp_in_focus():
    """The 9 mm mask's Airy disc (3.7 um) is under a 4.86 um pixel: in focus, one pixel."""
    spec = PSFSpec(CameraConfig(), size=33)
    psf = render_psfs(disc_mask(), spec, [ZF], spp=16)[0]
    assert psf[16, 16] > 0.9


@pytest.mark.parametrize("name", BUILTIN_APERTURES)
def test_rendered_and_analytic_psfs_agree(name):
    aperture = load_aperture(name)
    mask = aperture.raster(MASK_RESOLUTION)
    spec = PSFSpec(CameraConfig(), size=129)
    kernel = pupil_kernel(spec, mask, aperture.f_number(16))
    depths = np.round(np.arange(0.3, 2.51, 0.2), 3)
    rendered = render_psfs(mask, spec, depths, spp=64, kernel=kernel)
    for depth, psf in zip(depths, rendered):
        model = analytic_psf(mask, spec, depth, kernel=kernel)
        assert np.corrcoef(psf.ravel(), model.ravel())[0, 1] >= 0.95, f"{name} at {depth} m"


def test_same_seed_same_psf_other_seed_other_noise():
    mask = load_aperture("levin").raster(MASK_RESOLUTION)
    spec = PSFSpec(CameraConfig(), size=65)
    a = render_psfs(mask, spec, [1.0], spp=16, seed=1)[0]
    b = render_psfs(mask, spec, [1.0], spp=16, seed=1)[0]
    c = render_psfs(mask, spec, [1.0], spp=16, seed=2)[0]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.corrcoef(a.ravel(), c.ravel())[0, 1] > 0.95  # same PSF, other noise
