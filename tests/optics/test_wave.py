"""The wave PSF held to physics: Airy, the geometric limit, energy, the flip, sampling.

References are computed here from closed forms (Bessel functions for the Airy pattern
and its encircled energy) or from the mask raster itself, never from the project's own
earlier output.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import j0, j1
from skimage.transform import resize

from optisim import optics
from optisim.apertures import load_aperture
from optisim.config import CameraConfig, SensorConfig
from optisim.optics import wave
from optisim.render.psf import PSFSpec, analytic_psf, aperture_raster, geometric_psf, image_distance, wave_psf_of

F, ZF, LAMBDA = 0.016, 0.5, 850e-9
V = F * ZF / (ZF - F)


def disc(n: int = 512) -> np.ndarray:
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n - 0.5
    return (np.hypot(x, y) <= 0.5).astype(np.float32)


def mono_camera(pitch: float, size: int, **lens) -> CameraConfig:
    return CameraConfig(sensor=SensorConfig(size, size, pitch), bandwidth=0.0).with_focus(lens.get("zf", ZF))


def airy_image(size: int, pitch: float, diameter: float, distance: float, q: int = 8) -> np.ndarray:
    """The Airy pattern of a ``diameter`` pupil at ``distance``, integrated over pixels
    (``q`` x ``q`` samples each), unit sum over the patch."""
    s = (np.arange(size * q) + 0.5) / q - size / 2
    y, x = np.meshgrid(s, s, indexing="ij")
    arg = np.pi * np.hypot(x, y) * pitch * diameter / (LAMBDA * distance)
    image = (2 * j1(arg) / arg) ** 2
    image = image.reshape(size, q, size, q).mean(axis=(1, 3))
    return image / image.sum()


def airy_encircled(radius: float, diameter: float, distance: float) -> float:
    """Fraction of the Airy pattern's energy within ``radius`` (Rayleigh's closed form)."""
    x = np.pi * diameter * radius / (LAMBDA * distance)
    return float(1 - j0(x) ** 2 - j1(x) ** 2)


def encircled_radius(image: np.ndarray, pitch: float, fraction: float) -> float:
    h = image.shape[0]
    y, x = np.mgrid[0:h, 0:h] + 0.5 - h / 2
    r = np.hypot(x, y).ravel() * pitch
    order = np.argsort(r)
    return float(np.interp(fraction, np.cumsum(image.ravel()[order]) / image.sum(), r[order]))


def tv(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * float(np.abs(a.astype(np.float64) - b).sum())


def test_pinhole_in_focus_is_the_airy_pattern_at_the_working_f_number():
    pinhole = load_aperture("pinhole")
    diameter = 2 * pinhole.bounding_radius_mm * 1e-3
    pitch, size = 0.5e-6, 161
    spec = PSFSpec(mono_camera(pitch, size), size=size)
    out = wave_psf_of(aperture_raster(pinhole, spec, [ZF]), spec, ZF)
    airy = airy_image(size, pitch, diameter, V)
    for fraction in (0.5, 0.7, 0.84):
        assert encircled_radius(out.psf, pitch, fraction) == pytest.approx(
            encircled_radius(airy, pitch, fraction), rel=0.03), fraction
    # the first dark ring at 1.22 lambda v / D: the radial profile's first minimum
    h = size
    y, x = np.mgrid[0:h, 0:h] - h // 2
    ring = np.rint(np.hypot(x, y)).astype(int).ravel()
    profile = np.bincount(ring, out.psf.ravel()) / np.bincount(ring)
    i = int(np.argmax((profile[1:-1] < profile[:-2]) & (profile[1:-1] < profile[2:]))) + 1
    a, b, c = profile[i - 1:i + 2]
    minimum = (i + 0.5 * (a - c) / (a - 2 * b + c)) * pitch  # parabola through the three rings
    expected = optics.airy_radius(LAMBDA, optics.working_f_number(F, F / diameter, ZF))
    assert minimum == pytest.approx(expected, rel=0.03)
    assert expected == pytest.approx(1.22 * LAMBDA * V / diameter, rel=1e-3)
    # energy: the patch holds what the Airy pattern puts within its (square) reach
    inner = airy_encircled(size * pitch / 2, diameter, V)
    outer = airy_encircled(size * pitch / np.sqrt(2), diameter, V)
    assert inner <= out.captured <= outer


def test_open_disc_in_focus_is_the_airy_pattern_on_pixels():
    pitch, size = 4.86e-6, 21
    spec = PSFSpec(mono_camera(pitch, size), size=size)
    psf = analytic_psf(disc(), spec, ZF)
    assert tv(psf, airy_image(size, pitch, 9e-3, V)) <= 0.01
    assert psf[size // 2, size // 2] > 0.85  # most of the 3.7 um disc inside one 4.86 um pixel


def test_far_from_focus_the_wave_psf_tends_to_the_geometric_one():
    """TV(wave, geometric) of the open disc falls as the Fresnel number across it grows,
    within (1 + ln N_F) / (3 sqrt(N_F)): the edges' Fresnel fringes, sqrt(lambda dz) wide,
    over a blur growing as dz (the log: their slowly decaying ripple)."""
    pitch = 4.86e-6
    previous = 1.0
    for blur in (50e-6, 100e-6, 200e-6, 400e-6):
        vi = V / (1 - blur / 9e-3)  # in front of focus, blur diameter ``blur``
        depth = F * vi / (vi - F)
        size = int(1.2 * blur / pitch) // 2 * 2 + 9
        spec = PSFSpec(mono_camera(pitch, size), size=size)
        assert image_distance(spec.camera, depth) == pytest.approx(vi)
        distance = tv(analytic_psf(disc(), spec, depth), geometric_psf(disc(), spec, depth, subsamples=4))
        nf = wave.fresnel_number(9e-3, LAMBDA, V, vi)
        assert distance <= (1 + np.log(nf)) / (3 * np.sqrt(nf)), (blur, nf, distance)
        assert distance < previous
        previous = distance


def test_energy_is_conserved_and_the_psf_is_a_distribution():
    w = load_aperture("w")
    spec = PSFSpec(CameraConfig.preset("small"), size=41)
    mask = aperture_raster(w, spec, [1.0])
    out = wave_psf_of(mask, spec, 1.0)
    assert out.psf.dtype == np.float32 and out.psf.shape == (41, 41)
    assert out.psf.sum() == pytest.approx(1.0, abs=1e-5) and out.psf.min() >= 0
    # all the light through the mask lands on the patch, none is made or lost (Parseval)
    assert 0.99 <= out.captured <= 1.0 + 1e-4
    # a patch cutting the blur holds what the geometric image puts on it (N_F ~ 10^2 here)
    depth = 2.5
    geometric = geometric_psf(mask, spec, depth)
    for size in (5, 9):
        cut = (41 - size) // 2
        held = float(geometric[cut:cut + size, cut:cut + size].sum())
        assert wave_psf_of(mask, PSFSpec(spec.camera, size=size), depth).captured == pytest.approx(held, abs=0.03)


@pytest.mark.parametrize("near", [0.3, 0.4])
def test_w_flips_180_degrees_across_focus(near):
    """Beyond focus the image is the mask as stored; in front of it, rotated 180 deg."""
    w = load_aperture("w")
    far = ZF / (2 - ZF / near)  # the same blur diameter beyond focus
    camera = CameraConfig.preset("full")
    s = float(optics.blur_diameter_px(far, F, 16 / 9, ZF, camera.sensor.pixel_pitch))
    size = int(s) // 2 * 2 + 9
    spec = PSFSpec(camera, size=size)
    mask = aperture_raster(w, spec, [near, far])
    psf_near, psf_far = analytic_psf(mask, spec, near), analytic_psf(mask, spec, far)

    def corr(a, b):
        return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])

    assert corr(psf_near, np.rot90(psf_far, 2)) > 0.9
    assert corr(psf_near, psf_far) < corr(psf_near, np.rot90(psf_far, 2)) - 0.15
    n = int(round(s))
    template = np.zeros((size, size))
    c = size // 2 - n // 2
    template[c:c + n, c:c + n] = resize(mask.astype(np.float64), (n, n), anti_aliasing=True)
    assert corr(psf_far, template) > corr(psf_far, np.rot90(template, 2)) + 0.15


def test_the_sampling_check_refuses_an_aliasing_raster():
    spec = PSFSpec(CameraConfig.preset("full"), size=129)
    coarse = disc(128)
    z, zi = spec.camera.lens.sensor_distance, image_distance(spec.camera, 0.3)
    with pytest.raises(wave.UndersampledError, match="alias"):
        wave.wave_psf(coarse, 9e-3, sensor_distance=z, image_distance=zi, pixel_pitch=4.86e-6, size=129)
    with pytest.raises(wave.UndersampledError, match="openings span"):
        wave.wave_psf(disc(40), 9e-3, sensor_distance=z, image_distance=z, pixel_pitch=4.86e-6, size=3)
    # analytic_psf refines the raster instead (repeating cells: the same mask, sampled finer)
    refined = analytic_psf(coarse, spec, 0.3)
    direct = wave.wave_psf(np.kron(coarse, np.ones((8, 8), np.float32)), 9e-3, sensor_distance=z,
                           image_distance=zi, pixel_pitch=4.86e-6, size=129,
                           wavelengths=[850e-9 - 0.85e-9, 850e-9 + 0.85e-9]).psf
    assert tv(refined, direct) < 0.01


@pytest.mark.parametrize("name", ["w", "levin"])
def test_the_psf_is_converged_in_the_raster_and_the_period(name):
    """Twice the raster resolution (twice the period of the sampled pattern) changes
    the PSF by under 1 % in total variation, in focus and far from it."""
    aperture = load_aperture(name)
    spec = PSFSpec(CameraConfig.preset("full"), size=65)
    base = aperture_raster(aperture, spec, [0.3, 2.5])
    fine = aperture.raster(2 * base.shape[0])
    for depth in (0.3, 0.5, 2.5):
        assert tv(analytic_psf(base, spec, depth), analytic_psf(fine, spec, depth)) < 0.01, depth


def test_bandwidth_smooths_the_fringes():
    """The Airy rings scale with lambda: a broad line fills their dark rings."""
    pitch, size = 1e-6, 121
    pinhole = load_aperture("pinhole")
    contrasts = []
    for bandwidth in (0.0, 20e-9, 80e-9):
        camera = dataclasses_replace(mono_camera(pitch, size), bandwidth=bandwidth)
        spec = PSFSpec(camera, size=size)
        psf = analytic_psf(aperture_raster(pinhole, spec, [ZF]), spec, ZF)
        h = size
        y, x = np.mgrid[0:h, 0:h] - h // 2
        ring = np.rint(np.hypot(x, y)).astype(int).ravel()
        profile = (np.bincount(ring, psf.ravel()) / np.bincount(ring))[:60]
        # the third dark ring (3.24 lambda N) against the bright ring before it
        r3 = int(round(3.238 * LAMBDA * V / 1e-3 / pitch))
        r2 = int(round(2.679 * LAMBDA * V / 1e-3 / pitch))
        contrasts.append(profile[r3 - 1:r3 + 2].min() / profile[r2 - 1:r2 + 2].max())
    assert contrasts[0] < 0.05  # monochromatic: a dark ring
    assert contrasts[0] < contrasts[1] < contrasts[2]
    assert contrasts[2] > 5 * contrasts[0]


def test_the_spectral_sampling_is_converged():
    """An LED's 35 nm line: the rule's sample count against twice as many nodes."""
    import dataclasses

    from optisim.render.psf import spectrum

    camera = dataclasses.replace(CameraConfig.preset("full"), bandwidth=35e-9)
    spec = PSFSpec(camera, size=65)
    wavelengths, weights = spectrum(spec)
    assert len(wavelengths) > 1
    dense = wave.source_spectrum(850e-9, 35e-9, 2 * len(wavelengths))
    aperture = load_aperture("w")
    mask = aperture_raster(aperture, spec, [0.5, 0.8])
    for depth in (0.5, 0.8):  # in focus, where the fringes are finest, and out of it
        z, zi = camera.lens.sensor_distance, image_distance(camera, depth)
        common = dict(sensor_distance=z, image_distance=zi, pixel_pitch=camera.sensor.pixel_pitch, size=65)
        rule = wave.wave_psf(mask, 9e-3, wavelengths=wavelengths, weights=weights, **common).psf
        fine = wave.wave_psf(mask, 9e-3, wavelengths=dense[0], weights=dense[1], **common).psf
        mono = wave.wave_psf(mask, 9e-3, wavelengths=[850e-9], **common).psf
        # the line changes the W's PSF little (TV ~0.002); the rule's nodes get it within a tenth of that
        assert tv(rule, fine) < 0.1 * tv(mono, fine), depth
        assert tv(rule, fine) < 5e-4, depth


def test_the_source_spectrum_has_the_line_s_mean_and_width():
    wavelengths, weights = wave.source_spectrum(850e-9, 40e-9, 5)
    sigma = 40e-9 / (2 * np.sqrt(2 * np.log(2)))
    assert weights.sum() == pytest.approx(1.0)
    assert (weights * wavelengths).sum() == pytest.approx(850e-9, rel=1e-12)
    assert np.sqrt((weights * (wavelengths - 850e-9) ** 2).sum()) == pytest.approx(sigma, rel=1e-9)
    assert wave.spectral_sample_count(850e-9, 2e-9, 64) == 1  # a VCSEL line over a 129 px patch
    assert wave.spectral_sample_count(850e-9, 40e-9, 64) > 5


def dataclasses_replace(camera: CameraConfig, **changes) -> CameraConfig:
    import dataclasses

    return dataclasses.replace(camera, **changes)


def hcipy_tvs(name: str, preset: str, size: int, subsamples: int, depths) -> list[float]:
    """TV between the project's wave PSF and hcipy's at each depth (monochromatic)."""
    import dataclasses

    from hcipy_reference import hcipy_psf

    aperture = load_aperture(name)
    camera = dataclasses.replace(CameraConfig.preset(preset), bandwidth=0.0)
    spec = PSFSpec(camera, size=size)
    mask = aperture_raster(aperture, spec, depths)
    # hcipy rasterises the discs itself; the other masks' geometry comes as a raster of another resolution
    reference = 2 * aperture.bounding_radius_mm * 1e-3 if name in ("pinhole", "open") else aperture.raster(768)
    out = []
    for depth in depths:
        theirs = hcipy_psf(reference, 9e-3, sensor_distance=camera.lens.sensor_distance,
                           image_distance=image_distance(camera, depth), wavelength=LAMBDA,
                           pixel_pitch=camera.sensor.pixel_pitch, size=size, subsamples=subsamples)
        out.append(tv(analytic_psf(mask, spec, depth), theirs))
    return out


def test_agrees_with_hcipy_for_the_w_at_the_small_preset():
    pytest.importorskip("hcipy", reason="hcipy (the test extra) is not installed")
    tvs = hcipy_tvs("w", "small", 21, 32, [0.3, 0.5, 1.2, 2.5])
    assert max(tvs) <= 0.02, tvs


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pinhole", "open", "w", "levin"])
def test_agrees_with_hcipy_at_every_depth(name):
    """Target of the wave model: TV <= 0.02 against an independent library at every
    bank depth (measured: at most 0.004, README)."""
    pytest.importorskip("hcipy", reason="hcipy (the test extra) is not installed")
    tvs = hcipy_tvs(name, "full", 65, 8, np.round(np.arange(0.3, 2.51, 0.1), 3))
    assert max(tvs) <= 0.02, tvs


def test_the_psf_has_the_same_bits_whatever_the_blas_threads():
    """A PSF file, a bank and the events made from them are the same on every machine: the
    Fresnel sums do not depend on how many threads the matrix products run on (with two,
    they once differed in the last bits, up to 2e-8, enough to move an event across its
    threshold)."""
    from threadpoolctl import threadpool_limits

    from optisim.factory import bank
    from optisim.factory.recipe import load_recipe

    camera = bank.camera_for(load_recipe("quick"))
    aperture = load_aperture("w")
    spec = PSFSpec(camera, size=65)
    mask = aperture_raster(aperture, spec, [1.0])
    psfs = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads):
            psfs.append(wave_psf_of(mask, spec, 1.0).psf)
    assert np.array_equal(psfs[0], psfs[1])
