"""Point spread functions: rendered with Mitsuba, or from the analytic thin-lens model.

A PSF here is the image, on a square patch of sensor pixels centred on the optical
axis, of a single point at depth Z on that axis: the mask scaled to the blur diameter
of Eq. 1 (rotated 180 degrees in front of focus), convolved with the pupil's
diffraction pattern, integrated over pixels, normalised to unit sum.

:func:`render_psfs` traces light from a tiny emitter at each depth through the
coded-aperture sensor with Mitsuba's particle tracer; :func:`analytic_psf` splats the
scaled mask directly. Both add the same diffraction (:mod:`.diffraction`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.signal import fftconvolve

from .. import optics
from ..config import CameraConfig, SensorConfig
from .diffraction import diffraction_kernel, kernel_radius_px
from .sensor import MaskMount, sensor_dict

#: Raster resolution of the mask for sampling and for the diffraction integral; fine
#: enough that the diffraction pattern does not alias within +-400 um at 850 nm, f = 16 mm.
MASK_RESOLUTION = 512


@dataclasses.dataclass(frozen=True)
class PSFSpec:
    """What a set of PSFs is computed for."""

    camera: CameraConfig
    """Lens, focus distance and pixel pitch (the sensor size is replaced by ``size``)."""
    size: int = 129
    """Side of the square PSF patch in pixels (odd, so the axis is a pixel centre)."""
    diffraction: bool = True
    """Convolve with the pupil's diffraction pattern at ``camera.wavelength``."""

    def __post_init__(self) -> None:
        if self.size < 3 or self.size % 2 == 0:
            raise ValueError(f"PSF size must be odd and >= 3, got {self.size}")

    @property
    def patch_camera(self) -> CameraConfig:
        pitch = self.camera.sensor.pixel_pitch
        return dataclasses.replace(self.camera, sensor=SensorConfig(self.size, self.size, pitch))


def pupil_kernel(spec: PSFSpec, mask: np.ndarray, f_number: float) -> np.ndarray:
    """The diffraction kernel of ``mask`` for ``spec`` (a 1x1 identity when disabled).

    Args:
        f_number: f-number of the mask's openings (their bounding diameter), which sets
            how far the pattern reaches.
    """
    if not spec.diffraction:
        return np.ones((1, 1))
    cam = spec.camera
    radius = kernel_radius_px(f_number, cam.wavelength, cam.sensor.pixel_pitch)
    radius = min(radius, spec.size // 2)
    return diffraction_kernel(mask, cam.lens.mask_diameter, cam.wavelength, cam.lens.sensor_distance,
                              cam.sensor.pixel_pitch, radius)


def finish_psf(geometric: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Diffract a pixel-integrated geometric PSF and normalise it to unit sum."""
    psf = fftconvolve(geometric, kernel, mode="same") if kernel.size > 1 else geometric.astype(np.float64)
    psf = np.clip(psf, 0.0, None)  # FFT round-off
    total = psf.sum()
    if total <= 0:
        raise ValueError("PSF has no energy inside the patch")
    return (psf / total).astype(np.float32)


def analytic_geometric_psf(mask: np.ndarray, camera: CameraConfig, depth: float, size: int,
                           subsamples: int = 2) -> np.ndarray:
    """The mask scaled by Eq. 1 and flipped across Z_f, integrated over pixels.

    Every open raster cell is split into ``subsamples``^2 points weighted by its
    transmission and splatted into the pixel its image falls in: exact box integration
    at every scale, including blur smaller than a pixel.
    """
    lens = camera.lens
    pitch = camera.sensor.pixel_pitch
    scale = optics.signed_blur_diameter(depth, lens.focal_length, lens.f_number, lens.focus_distance) / pitch
    n = mask.shape[0]
    rows, cols = np.nonzero(mask > 0)
    k = subsamples
    offsets = (np.arange(k) + 0.5) / k
    oy, ox = np.meshgrid(offsets, offsets, indexing="ij")
    # mask coordinates in [-0.5, 0.5] of the frame, x right, y down as seen from the sensor
    mx = ((cols[:, None] + ox.ravel()[None, :]) / n - 0.5).ravel()
    my = ((rows[:, None] + oy.ravel()[None, :]) / n - 0.5).ravel()
    weight = np.repeat(mask[rows, cols], k * k)
    # beyond focus the image is the mask as stored; in front of focus it is rotated 180 degrees
    x = size / 2 + mx * scale
    y = size / 2 + my * scale
    image, _, _ = np.histogram2d(y, x, bins=size, range=[[0, size], [0, size]], weights=weight)
    return image


def analytic_psf(mask: np.ndarray, spec: PSFSpec, depth: float, kernel: np.ndarray | None = None,
                 f_number: float | None = None) -> np.ndarray:
    """The fast analytic PSF at ``depth`` (unit sum, float32, ``spec.size`` square).

    Example:
        >>> from optisim.config import CameraConfig
        >>> disc = (np.hypot(*np.mgrid[-1:1:64j, -1:1:64j]) <= 1).astype(np.float32)
        >>> psf = analytic_psf(disc, PSFSpec(CameraConfig(), size=65, diffraction=False), 1.0)
        >>> round(float(psf.sum()), 5), psf.shape
        (1.0, (65, 65))
    """
    if kernel is None:
        kernel = pupil_kernel(spec, mask, f_number if f_number is not None else spec.camera.lens.f_number)
    return finish_psf(analytic_geometric_psf(mask, spec.camera, depth, spec.size), kernel)


def _emitter_transform(depth: float, radius: float):
    import mitsuba as mi

    # a disk facing the camera (its normal along -z), centred on the optical axis
    return mi.ScalarTransform4f().translate([0.0, 0.0, depth]).rotate([1, 0, 0], 180).scale(radius)


def render_psfs(mask: np.ndarray, spec: PSFSpec, depths: Sequence[float], *, spp: int = 64, seed: int = 0,
                mount: MaskMount = MaskMount(), kernel: np.ndarray | None = None,
                f_number: float | None = None, on_depth=None) -> list[np.ndarray]:
    """Render the PSF at each depth with Mitsuba's particle tracer (variant already set).

    The point is a disk emitter a tenth of a pixel's footprint across, facing the lens;
    light paths from it are connected to the sensor through mask samples. One scene is
    built and the emitter moved between depths, so the kernels compile once.

    Args:
        mask: (n, n) transmission raster of the aperture.
        spec: camera and patch size.
        depths: metres, each > f.
        spp: light paths per patch pixel.
        seed: sampler seed (the same seed gives the same PSFs).
        mount: pupil or physical mask placement.
        kernel: a precomputed :func:`pupil_kernel` (computed here if omitted).
        f_number: f-number of the openings, for the kernel's reach.
        on_depth: called after each depth (for progress bars).
    """
    import mitsuba as mi

    cam = spec.patch_camera
    if kernel is None:
        kernel = pupil_kernel(spec, mask, f_number if f_number is not None else cam.lens.f_number)
    footprint = cam.sensor.pixel_pitch / cam.lens.sensor_distance  # radians per pixel
    first = float(depths[0])
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "ptracer", "max_depth": 2},
        "sensor": sensor_dict(cam, mask, mount=mount, spp=spp, seed=seed),
        "point": {
            "type": "disk",
            "to_world": _emitter_transform(first, 0.05 * footprint * first),
            "emitter": {"type": "area", "radiance": {"type": "uniform", "value": 1.0}},
        },
    })
    params = mi.traverse(scene)
    out = []
    for depth in depths:
        depth = float(depth)
        params["point.to_world"] = _emitter_transform(depth, 0.05 * footprint * depth)
        params.update()
        image = np.array(mi.render(scene, seed=seed, spp=spp), dtype=np.float64)[..., 0]
        out.append(finish_psf(image, kernel))
        if on_depth is not None:
            on_depth()
    return out
