"""Image formation in one torch graph: mask transmission -> PSF -> event frame -> depth loss.

Every step is the model the rest of optisim uses, written so that gradients flow to the
mask:

* **PSF** (:func:`psf`): the scalar Fresnel model of :mod:`optisim.optics.wave` that
  :func:`optisim.render.psf.analytic_psf` computes: the pupil times the separable defocus
  chirp, a zero-padded inverse FFT, |U|^2, the fixed pixel-integration matrices of the
  band-limited intensity (``K_y I K_x^T``), each wavelength of the source line normalised
  by its total (Parseval), summed and normalised to unit sum over the patch. Every
  operation is linear or a product, so the PSF is differentiable in the transmission.
  The difference from numpy: the pupil is not cropped to its openings (they move while
  the mask is optimised); the padded FFT of the whole frame samples the same
  band-limited intensity, so the PSF is the same. With diffraction off it is the ray
  limit, the scaled mask: each cell's subsamples splatted into the pixel they fall in,
  a separable product ``R_y M R_x^T`` with fixed count matrices (:func:`splat_matrices`),
  exactly :func:`optisim.render.psf.geometric_psf`.
* **Event frame** (:func:`expected_counts`): the pixel fires an event each time its log
  intensity moves one contrast threshold C from the memorised level, so over a window
  of frames it fires about ``sum_t |L(I_t) - L(I_{t-1})| / C`` events (the ESIM
  invariant of the emulator, without the refractory period, mismatch and noise), with
  the emulator's own log response ``L`` (linear below ``linear_intensity``). The coded
  frames ``I_t`` are the sharp (pinhole) frames of a wall convolved with the PSF at its
  depth and scaled by the open fraction, as the factory's bank does.
* **Network and loss**: :class:`optisim.train.model.DepthNet` and the masked L1 of the
  training loop.
* **Discriminability** (:func:`discriminability`): Levin et al.'s symmetric KL divergence
  between the image distributions under two PSFs, :func:`optisim.design.criteria.discriminability`
  in torch, and from it :func:`depth_bound`, so a design can reward telling neighbouring
  depths apart where its network cannot yet.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
import torch.nn.functional as F

from ..config import CameraConfig
from ..events import EmulatorConfig
from ..optics import wave


def _distances(camera: CameraConfig, depth: float) -> tuple[float, float]:
    """(sensor, image) distances behind the lens for the pupil mount: v and v' = f Z / (Z - f)."""
    f = camera.lens.focal_length
    return camera.lens.sensor_distance, f * depth / (depth - f)


def splat_matrices(camera: CameraConfig, depth: float, size: int, n: int, subsamples: int = 2
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(R_y, R_x)``, each ``(size, n)``: how many of a raster row's (column's)
    ``subsamples`` fall in each image row (column) at ``depth``.

    ``R_y @ M @ R_x.T`` is the histogram of :func:`optisim.render.psf.geometric_psf` of
    an ``(n, n)`` mask ``M`` in the pupil mount (same points, same pixel edges, flipped
    in front of focus).
    """
    z, zi = _distances(camera, depth)
    scale = (z / zi - 1) * camera.lens.mask_diameter / camera.sensor.pixel_pitch
    offsets = (np.arange(subsamples) + 0.5) / subsamples
    coord = size / 2 + ((np.arange(n)[:, None] + offsets[None, :]) / n - 0.5) * scale  # (n, subsamples)
    bins = np.floor(coord).astype(np.int64)
    bins[coord == size] = size - 1  # numpy's histogram closes its last bin on the right
    inside = (coord >= 0) & (coord <= size)
    matrix = np.zeros((size, n))
    for k in range(subsamples):
        np.add.at(matrix, (bins[inside[:, k], k], np.nonzero(inside[:, k])[0]), 1.0)
    return matrix, matrix.copy()


@dataclasses.dataclass(frozen=True)
class Fresnel:
    """The fixed parts of the wave PSF at one depth: chirps and pixel matrices per wavelength."""

    chirps: torch.Tensor
    """(wavelengths, n) complex: the separable defocus chirp along rows (and columns)."""
    boxes: torch.Tensor
    """(wavelengths, size, count) pixel-integration matrices of the padded intensity."""
    weights: torch.Tensor
    """(wavelengths,) spectral weights, unit sum."""
    periods: torch.Tensor
    """(wavelengths,) period lambda v / da of the sampled pattern, metres."""
    count: int
    """Padded FFT length."""


@dataclasses.dataclass(frozen=True)
class PSFModel:
    """The fixed matrices of the PSF at a set of depths, for masks rastered at ``n``."""

    camera: CameraConfig
    """Lens, focus, pixel pitch and source spectrum."""
    depths: tuple[float, ...]
    """Depths, metres."""
    size: int
    """PSF patch side, pixels (odd)."""
    n: int
    """Mask raster side the model takes."""
    repeat: int
    """Each raster cell repeated ``repeat`` x ``repeat`` times, as analytic_psf refines a
    raster too coarse for the patch."""
    rows: torch.Tensor
    """(depths, size, n * repeat) row splat matrices (ray limit)."""
    cols: torch.Tensor
    """(depths, size, n * repeat) column splat matrices."""
    fresnel: tuple[Fresnel, ...] | None
    """Wave optics per depth; None for the ray limit."""
    dtype: torch.dtype = torch.float64
    """Real precision of the wave computation (float32 halves the FFTs' cost; the
    numpy model itself runs in complex64)."""

    @classmethod
    def build(cls, camera: CameraConfig, depths, size: int, n: int, diffraction: bool = True,
              dtype: torch.dtype = torch.float64) -> PSFModel:
        """As :func:`optisim.render.psf.analytic_psf` samples its PSFs (pupil mount)."""
        from ..render.psf import PSFSpec, spectrum

        frame = camera.lens.mask_diameter
        wavelengths, weights = spectrum(PSFSpec(camera, size=size))
        repeat = 1
        if diffraction:
            for depth in depths:
                z, zi = _distances(camera, float(depth))
                extent = abs(1 / z - 1 / zi) * z * frame / 2 * math.sqrt(2)
                limit = wave.pupil_spacing_limit(float(wavelengths.min()), z, extent, camera.sensor.pixel_pitch,
                                                 size)
                repeat = max(repeat, math.ceil(frame / n / limit - 1e-9))
        m = n * repeat
        mats = [splat_matrices(camera, float(z), size, m) for z in depths]
        rows = torch.from_numpy(np.stack([a for a, _ in mats]))
        cols = torch.from_numpy(np.stack([b for _, b in mats]))
        fresnel = None
        if diffraction:
            da = frame / m
            centre = np.arange(m) * da + da / 2 - frame / 2
            count = wave.transform_length(m)
            fresnel = []
            for depth in depths:
                z, zi = _distances(camera, float(depth))
                defocus = 1.0 / z - 1.0 / zi
                chirps = np.stack([np.exp(1j * np.pi * defocus * centre**2 / w) for w in wavelengths])
                periods = np.array([w * z / da for w in wavelengths])
                boxes = np.stack([wave.pixel_box_matrix(count, p, camera.sensor.pixel_pitch, size) for p in periods])
                complex_dtype = torch.complex128 if dtype == torch.float64 else torch.complex64
                fresnel.append(Fresnel(torch.from_numpy(chirps).to(complex_dtype), torch.from_numpy(boxes).to(dtype),
                                       torch.from_numpy(weights / weights.sum()).to(dtype),
                                       torch.from_numpy(periods).to(dtype), count))
            fresnel = tuple(fresnel)
        return cls(camera, tuple(float(z) for z in depths), size, n, repeat, rows, cols, fresnel, dtype)

    def to(self, device: torch.device | str) -> PSFModel:
        """The model with its matrices on ``device``."""
        fresnel = None if self.fresnel is None else tuple(
            dataclasses.replace(f, chirps=f.chirps.to(device), boxes=f.boxes.to(device),
                                weights=f.weights.to(device), periods=f.periods.to(device)) for f in self.fresnel)
        return dataclasses.replace(self, rows=self.rows.to(device), cols=self.cols.to(device), fresnel=fresnel)


def psf(mask: torch.Tensor, model: PSFModel) -> torch.Tensor:
    """(depths, size, size) unit-sum PSFs of the (n, n) transmission ``mask`` (float64 in
    the ray limit, the model's ``dtype`` in wave optics)."""
    m = mask.to(torch.float64)
    if model.repeat > 1:
        m = m.repeat_interleave(model.repeat, 0).repeat_interleave(model.repeat, 1)
    if model.fresnel is None:
        geometric = model.rows @ m @ model.cols.transpose(1, 2)
        return geometric / geometric.sum(dim=(1, 2), keepdim=True)
    out = []
    for f in model.fresnel:
        field = f.chirps[:, :, None] * m.to(f.chirps.dtype) * f.chirps[:, None, :]  # (wavelengths, m, m)
        u = torch.fft.ifft2(field, s=(f.count, f.count))  # the plus-sign transform: upright image
        intensity = u.real**2 + u.imag**2
        patch = (f.boxes @ intensity @ f.boxes.transpose(1, 2)).clamp_min(0.0)
        total = intensity.mean(dim=(1, 2)) * f.periods**2
        p = (f.weights[:, None, None] * patch / total[:, None, None]).sum(0)
        out.append(p / p.sum())
    return torch.stack(out)


def log_intensity(intensity: torch.Tensor, config: EmulatorConfig) -> torch.Tensor:
    """The emulator's photoreceptor response: log above ``linear_intensity``, its tangent below."""
    a = config.linear_intensity
    return torch.log(intensity.clamp_min(a)) + intensity.clamp_max(a) / a - 1.0


def expected_counts(frames: torch.Tensor, config: EmulatorConfig) -> torch.Tensor:
    """Expected events per pixel over a window of frames (T, ..., H, W): the summed
    |change of log intensity| over the mean contrast threshold."""
    level = log_intensity(frames, config)
    threshold = 0.5 * (config.threshold_on + config.threshold_off)
    # |x| has no gradient at 0 (a still, unlit pixel): a smooth |x| with a tiny floor
    change = torch.sqrt((level[1:] - level[:-1]) ** 2 + 1e-12)
    return change.sum(dim=0) / threshold


def same_convolution(images: torch.Tensor, psfs: torch.Tensor, which: torch.Tensor | None = None) -> torch.Tensor:
    """Images convolved with PSFs (K, s, s), cropped to the images ('same'), by FFT: image
    i of (N, H, W) with PSF ``which[i]``, or, without ``which``, images (K, ..., H, W) of
    depth k each with PSF k. One transform per PSF, not per image."""
    from scipy.fft import next_fast_len

    h, w = images.shape[-2:]
    s = psfs.shape[-1]
    # any length from h + s - 1 on gives the linear convolution; one of small primes is
    # a quarter faster than, say, 410 = 2 x 5 x 41
    shape = (next_fast_len(h + s - 1, real=True), next_fast_len(w + s - 1, real=True))
    kernels = torch.fft.rfft2(psfs, s=shape)
    kernels = kernels[which] if which is not None else kernels.reshape(
        kernels.shape[:1] + (1,) * (images.ndim - 3) + kernels.shape[1:])
    full = torch.fft.irfft2(torch.fft.rfft2(images.to(psfs.dtype), s=shape) * kernels, s=shape)
    r = s // 2
    return full[..., r:r + h, r:r + w]


def coded_frames(sharp: torch.Tensor, psfs: torch.Tensor, open_fraction: torch.Tensor) -> torch.Tensor:
    """Sharp frames (K, T, H, W) of walls at K depths, each convolved with its depth's PSF
    (K, s, s) and scaled by the open fraction: the factory's coded image."""
    return (same_convolution(sharp, psfs) * open_fraction).clamp_min(0.0)


def coded_walls(mask: torch.Tensor, model: PSFModel, sharp: torch.Tensor, supersample: int = 1,
                psfs: torch.Tensor | None = None) -> torch.Tensor:
    """(K, T, H, W) coded frames of the walls at the model's depths through ``mask``, as
    the bank's convolution renderer forms them: the sharp frames (K, T, kH, kW) on k x k
    sub-pixels convolved with the PSF at their pitch (the model's camera), then the mean
    over each pixel's sub-pixels (a whole-pixel sharp image and a pixel-integrated PSF
    would integrate each dot over a pixel twice). ``psfs``: the model's PSFs of ``mask``,
    where they are already computed."""
    psfs = (psf(mask, model) if psfs is None else psfs).to(sharp.dtype)  # float32 frames: the FFTs need no more
    fraction = mask.to(torch.float64).mean() / _disc_fraction(mask.shape[0])
    coded = coded_frames(sharp, psfs, fraction)
    if supersample == 1:
        return coded
    k, t, h, w = coded.shape
    return F.avg_pool2d(coded.reshape(k * t, 1, h, w), supersample).reshape(k, t, h // supersample, w // supersample)


def wall_event_frames(mask: torch.Tensor, model: PSFModel, sharp: torch.Tensor, config: EmulatorConfig,
                      supersample: int = 1, psfs: torch.Tensor | None = None) -> torch.Tensor:
    """(K, H, W) expected event counts of the walls at the model's depths through ``mask``
    (:func:`coded_walls`)."""
    return expected_counts(coded_walls(mask, model, sharp, supersample, psfs).transpose(0, 1), config)


def _disc_fraction(n: int) -> float:
    """Share of the bounding square covered by the frame disc (open fraction is of the disc)."""
    c = (np.arange(n) + 0.5) / n - 0.5
    return float(np.mean(np.hypot(*np.meshgrid(c, c)) <= 0.5))


def discriminability(psfs: torch.Tensor, noise: float) -> torch.Tensor:
    """(K - 1,) symmetric KL divergences (nats) between the image distributions of
    neighbouring PSFs of (K, s, s), under the 1/f prior with sensor noise ``noise``:
    :func:`optisim.design.criteria.discriminability` of each pair."""
    from .criteria import one_over_f_prior

    size = psfs.shape[-1]
    prior = torch.from_numpy(one_over_f_prior(size)).to(device=psfs.device, dtype=psfs.dtype)
    centred = torch.fft.ifftshift(psfs / psfs.sum(dim=(1, 2), keepdim=True), dim=(1, 2))
    k = torch.fft.fft2(centred)
    spectra = (k.real**2 + k.imag**2) * prior + noise**2
    a, b = spectra[:-1], spectra[1:]
    return 0.5 * (a / b + b / a - 2.0).sum(dim=(1, 2))


def depth_bound(psfs: torch.Tensor, gaps: torch.Tensor, noise: float) -> torch.Tensor:
    """Mean over neighbouring PSFs (K, s, s), ``gaps`` (K - 1,) metres apart, of the
    Cramer-Rao bound dZ / sqrt(J) on a depth read from one patch: the symmetric KL
    divergence J of :func:`discriminability` is about the Fisher information times dZ^2."""
    j = discriminability(psfs.to(torch.float64), noise)
    return (gaps / j.clamp_min(1e-12).sqrt()).mean()


def masked_l1(pred: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Mean |pred - depth| over pixels with a depth (> 0)."""
    valid = depth > 0
    return (pred - depth).abs()[valid].mean()
