"""Scalar wave optics of a coded mask: the defocused PSF by Fresnel diffraction.

A point whose image forms at distance v' behind a pupil P(a) is seen on a sensor at
distance v as the Fresnel diffraction pattern

    I(x) = | sum_a P(a) exp(i pi |a|^2 (1/v - 1/v') / lambda) exp(2 pi i x.a / (lambda v)) |^2

(the paraxial wave counterpart of the ideal thin lens of Eq. 1). Far from focus its
stationary phase maps a to x = (v / v' - 1) a, the geometric image of the mask (rotated
180 degrees in front of focus, where v' > v); in focus it is the Fraunhofer pattern.
Coordinates here are those of the upright image, as the rest of the project uses them:
row and column indices of the pupil raster map to rows and columns of the image.

How it is computed, exactly for the sampled pupil:

1. the pupil raster (amplitude transmission, e.g. the open coverage of each cell of a
   binary mask) is cropped to its openings and multiplied by the defocus chirp, which
   is separable;
2. a zero-padded FFT of at least twice its size samples the intensity at the Nyquist
   rate of |U|^2 over one period L = lambda v / da of the sampled pupil's pattern;
3. the sensor pixels integrate that band-limited intensity over their boxes: a fixed
   linear map (periodic sinc times the pixel's sinc, one small matrix per axis,
   cached across depths) takes the Nyquist samples to the patch.

The sampling is checked, not assumed (:func:`check_sampling`): the period L must hold
the patch, the geometric image and a patch-width of margin for the lobes, or the
pattern would alias into the patch; and the pupil raster must resolve the openings.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import numpy as np
import scipy.fft
from threadpoolctl import threadpool_limits

__all__ = ["WavePSF", "UndersampledError", "wave_psf", "check_sampling", "pupil_spacing_limit",
           "source_spectrum", "spectral_sample_count", "open_bounds", "mean_stroke_width", "fresnel_number",
           "MIN_PUPIL_CELLS"]

#: Fewest raster cells across the openings' bounding box: below it a pinhole is a
#: handful of graded cells and its Airy pattern is off by more than a percent.
MIN_PUPIL_CELLS = 48


class UndersampledError(ValueError):
    """The pupil raster is too coarse for the patch asked for (the pattern would alias)."""


@dataclasses.dataclass(frozen=True)
class WavePSF:
    """A pixel-integrated wave PSF and how much of its energy the patch holds."""

    psf: np.ndarray
    """(size, size) float32, unit sum over the patch."""
    captured: float
    """Fraction of the light through the pupil that falls on the patch (Parseval)."""


def open_bounds(pupil: np.ndarray) -> tuple[slice, slice]:
    """Rows and columns of the smallest box holding every open cell."""
    rows = np.flatnonzero(pupil.any(axis=1))
    cols = np.flatnonzero(pupil.any(axis=0))
    if rows.size == 0:
        raise ValueError("the pupil has no opening")
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def mean_stroke_width(pupil: np.ndarray, pupil_width: float) -> float:
    """Mean width of the openings, 2 area / perimeter, metres (a disc: half its diameter).

    The perimeter is the total variation of the coverage raster, which counts each
    edge crossing once whatever the edge's grey level.
    """
    p = np.asarray(pupil, dtype=np.float64)
    cell = pupil_width / p.shape[0]
    perimeter = (np.abs(np.diff(p, axis=0, prepend=0, append=0)).sum()
                 + np.abs(np.diff(p, axis=1, prepend=0, append=0)).sum()) * cell
    return 2 * p.sum() * cell * cell / perimeter * (np.pi / 4)  # staircase perimeter of a curve is 4/pi too long


def fresnel_number(width: float, wavelength: float, sensor_distance: float, image_distance: float) -> float:
    """w^2 |1/v - 1/v'| / lambda: the number of Fresnel zones across an opening of width w.

    Large: the geometric image of the mask; small: its Fraunhofer pattern.
    """
    return width * width * abs(1 / sensor_distance - 1 / image_distance) / wavelength


def pupil_spacing_limit(wavelength: float, sensor_distance: float, image_extent: float, pixel_pitch: float,
                        size: int) -> float:
    """The coarsest pupil spacing da that keeps the sampled pattern from aliasing, metres.

    The sampled pupil's pattern repeats every L = lambda v / da. The repeat must lie
    beyond the patch's half-width X, the farthest geometric image point G and a
    further X of margin for the diffraction lobes: L >= 2 X + G.

    Args:
        image_extent: G, the largest distance of the geometric image from the axis, metres.
    """
    half = size * pixel_pitch / 2
    return wavelength * sensor_distance / (2 * half + image_extent)


def check_sampling(pupil_cells: tuple[int, int], da: float, wavelength: float, sensor_distance: float,
                   image_extent: float, pixel_pitch: float, size: int) -> None:
    """Raise :class:`UndersampledError` unless the sampling is converged (see module doc)."""
    limit = pupil_spacing_limit(wavelength, sensor_distance, image_extent, pixel_pitch, size)
    if da > limit * (1 + 1e-9):
        raise UndersampledError(
            f"pupil raster spacing {da * 1e6:.2f} um is coarser than the {limit * 1e6:.2f} um that a "
            f"{size} px patch needs at {wavelength * 1e9:.0f} nm (the pattern would alias); "
            f"raster the mask at least {da / limit:.2f}x finer")
    if max(pupil_cells) < MIN_PUPIL_CELLS:
        raise UndersampledError(
            f"the openings span only {max(pupil_cells)} raster cells (at least {MIN_PUPIL_CELLS} needed to "
            f"resolve them); raster the mask at least {MIN_PUPIL_CELLS / max(pupil_cells):.2f}x finer")


def source_spectrum(wavelength: float, bandwidth: float, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Wavelengths and weights (sum 1) of a Gaussian line of FWHM ``bandwidth``.

    Gauss-Hermite nodes: ``count`` of them integrate any PSF that varies with
    wavelength as a polynomial of degree 2 count - 1 exactly.
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if bandwidth <= 0 or count == 1:
        return np.array([wavelength]), np.array([1.0])
    nodes, weights = np.polynomial.hermite_e.hermegauss(count)
    sigma = bandwidth / (2 * np.sqrt(2 * np.log(2)))
    return wavelength + sigma * nodes, weights / weights.sum()


def spectral_sample_count(wavelength: float, bandwidth: float, reach_px: float, maximum: int = 15) -> int:
    """Wavelength samples for a line of FWHM ``bandwidth``: diffraction features at
    ``reach_px`` pixels from the axis move by reach * bandwidth / lambda pixels across
    the line; one sample per half pixel of that motion, and 1 for a line that moves
    them less than a quarter pixel."""
    motion = reach_px * bandwidth / wavelength
    return int(min(maximum, 1 + round(2 * motion)))


@functools.lru_cache(maxsize=64)
def pixel_box_matrix(count: int, period: float, pixel_pitch: float, size: int) -> np.ndarray:
    """(size, count) real map from ``count`` Nyquist samples of a periodic intensity
    (period ``period``, sample j at j period / count) to its integral over each pixel
    of a patch centred on 0.

    Interpolating the trigonometric polynomial through the samples and integrating it
    over a pixel box gives K(t) = (p / N) sum_{|m| < N/2} sinc(p m / L) exp(2 pi i m t / L),
    t the offset from a sample to the pixel centre; its sum over m is one FFT per row.
    """
    m = np.fft.fftfreq(count, 1.0 / count)  # 0, 1, ..., -1 in FFT order
    weight = pixel_pitch * np.sinc(pixel_pitch * m / period)
    if count % 2 == 0:
        weight[count // 2] = 0.0  # |m| = N/2: beyond the intensity's band, which stops at N/2 - 1
    centres = (np.arange(size) - (size - 1) / 2) * pixel_pitch
    rows = weight[None, :] * np.exp(2j * np.pi * np.outer(centres, m) / period)
    return (np.fft.fft(rows, axis=1).real / count).astype(np.float32)


def transform_length(n: int) -> int:
    """FFT length for a pupil of ``n`` samples: twice it (Nyquist sampling of the
    intensity), rounded up to a fast size."""
    return scipy.fft.next_fast_len(2 * n)


def _monochromatic(pupil: np.ndarray, rows: np.ndarray, cols: np.ndarray, da: float, wavelength: float,
                   sensor_distance: float, defocus: float, pixel_pitch: float, size: int) -> tuple[np.ndarray, float]:
    """Pixel-integrated intensity on the patch and its total over one period (same units)."""
    chirp_r = np.exp(1j * np.pi * defocus * rows * rows / wavelength).astype(np.complex64)
    chirp_c = np.exp(1j * np.pi * defocus * cols * cols / wavelength).astype(np.complex64)
    field = chirp_r[:, None] * pupil * chirp_c[None, :]
    shape = (transform_length(pupil.shape[0]), transform_length(pupil.shape[1]))
    # a plus-sign transform: upright image coordinates (the real image on the sensor is inverted)
    u = scipy.fft.ifft2(field, s=shape, workers=-1)
    intensity = (u.real * u.real + u.imag * u.imag).astype(np.float32)
    period = wavelength * sensor_distance / da
    ky = pixel_box_matrix(shape[0], period, pixel_pitch, size)
    kx = pixel_box_matrix(shape[1], period, pixel_pitch, size)
    patch = ky @ intensity @ kx.T
    total = float(intensity.astype(np.float64).mean()) * period * period
    return np.clip(patch, 0.0, None), total


def wave_psf(pupil: np.ndarray, pupil_width: float, *, sensor_distance: float, image_distance: float,
             pixel_pitch: float, size: int, wavelengths: Sequence[float] = (850e-9,),
             weights: Sequence[float] | None = None) -> WavePSF:
    """The PSF of a point imaged at ``image_distance`` through ``pupil``, on a sensor
    ``sensor_distance`` behind it: Fresnel diffraction, integrated over pixels and over
    the source spectrum, unit sum over the ``size`` x ``size`` patch centred on the axis.

    Args:
        pupil: (n, n) amplitude transmission over a square of side ``pupil_width``
            centred on the axis (row 0 the top, column 0 the left as the image shows them).
        pupil_width: metres.
        sensor_distance: v, pupil plane to sensor, metres.
        image_distance: v', pupil plane to the point's image, metres (v' = v in focus).
        pixel_pitch: metres.
        size: patch side in pixels (odd, so the axis is a pixel centre).
        wavelengths: metres.
        weights: spectral weight of each wavelength (equal when omitted).

    Raises:
        UndersampledError: the raster is too coarse for the patch or for the openings.

    Example (the 1 mm pinhole at f/16 in focus, 4.86 um pixels: the Airy pattern):
        >>> y, x = (np.mgrid[0:128, 0:128] + 0.5) / 128 - 0.5
        >>> hole = (np.hypot(x, y) <= 0.5).astype(np.float32)
        >>> out = wave_psf(hole, 1e-3, sensor_distance=0.0165, image_distance=0.0165, pixel_pitch=4.86e-6, size=33)
        >>> round(float(out.psf.sum()), 4), round(float(out.captured), 2)
        (1.0, 0.97)
    """
    pupil = np.asarray(pupil, dtype=np.float32)
    if pupil.ndim != 2 or pupil.shape[0] != pupil.shape[1]:
        raise ValueError(f"pupil must be a square raster, got shape {pupil.shape}")
    if size < 1 or size % 2 == 0:
        raise ValueError(f"size must be odd and positive, got {size}")
    wavelengths = np.asarray(wavelengths, dtype=np.float64)
    weights = np.ones(len(wavelengths)) if weights is None else np.asarray(weights, dtype=np.float64)
    weights = weights / weights.sum()
    n = pupil.shape[0]
    da = pupil_width / n
    rs, cs = open_bounds(pupil)
    crop = pupil[rs, cs]
    centre = np.arange(n) * da + da / 2 - pupil_width / 2
    rows, cols = centre[rs], centre[cs]
    defocus = 1.0 / sensor_distance - 1.0 / image_distance
    extent = abs(defocus) * sensor_distance * max(np.abs(rows).max(), np.abs(cols).max()) * np.sqrt(2)
    check_sampling(crop.shape, da, float(wavelengths.min()), sensor_distance, extent, pixel_pitch, size)
    psf = np.zeros((size, size), np.float64)
    captured = 0.0
    # one BLAS thread: a threaded matrix product sums in an order set by the thread count,
    # and the PSF's last bits would then differ between machines (and move events across
    # their threshold); one thread is as fast at these sizes
    with threadpool_limits(limits=1):
        for wavelength, weight in zip(wavelengths, weights):
            patch, total = _monochromatic(crop, rows, cols, da, float(wavelength), sensor_distance, defocus,
                                          pixel_pitch, size)
            psf += weight * patch / total
            captured += weight * float(patch.sum()) / total
    return WavePSF((psf / psf.sum()).astype(np.float32), captured)


def rotate_mask(mask: np.ndarray, degrees: float) -> np.ndarray:
    """The mask raster turned counter-clockwise (as shown, row 0 on top) about its centre:
    a mask mounted at an angle."""
    if degrees == 0:
        return mask
    from scipy import ndimage

    return np.clip(ndimage.rotate(mask, degrees, reshape=False, order=1, mode="constant"), 0, 1)
