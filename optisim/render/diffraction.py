"""Diffraction of the mask pupil at the design wavelength (scalar Fraunhofer optics).

The in-focus image of a point through a pupil P is |F{P}|^2 evaluated at sensor
coordinates x / (lambda v). A defocused coded-aperture PSF is modelled, as in the
design notes, as the geometric image of the mask (Eq. 1) convolved with this pattern:
exact in both limits (in focus it is the Airy-like pattern; far out of focus the
geometric image dominates), and what makes the 1 mm pinhole diffraction-limited
(Airy disc of 33 um at f/16, 850 nm) while the open 9 mm mask stays sharp (3.7 um).

The transform is a matrix Fourier transform (separable DFT evaluated directly at the
pixel offsets wanted), so no FFT padding or resampling is needed.
"""

from __future__ import annotations

import numpy as np


def diffraction_kernel(pupil: np.ndarray, frame_diameter: float, wavelength: float, sensor_distance: float,
                       pixel_pitch: float, radius_px: int) -> np.ndarray:
    """Point-sampled in-focus diffraction PSF at integer pixel offsets, unit sum.

    Args:
        pupil: (n, n) transmission of the mask over its frame's bounding square
            (row 0 at the top as seen from the sensor; the pattern is centrosymmetric
            for a real pupil, so orientation does not matter).
        frame_diameter: side of the square the raster spans, metres.
        wavelength: metres.
        sensor_distance: lens-to-sensor distance v, metres.
        pixel_pitch: metres.
        radius_px: the kernel spans offsets -radius..radius pixels.

    Returns:
        (2 r + 1, 2 r + 1) float64 kernel; the geometric PSF (already integrated over
        pixels by the renderer) convolved with it gives the diffracted PSF.
    """
    pupil = np.asarray(pupil, dtype=np.float64)
    n = pupil.shape[0]
    a = (np.arange(n) + 0.5) * (frame_diameter / n) - frame_diameter / 2  # pupil coordinates
    x = np.arange(-radius_px, radius_px + 1) * pixel_pitch  # sensor offsets
    phase = np.exp(-2j * np.pi * np.outer(x, a) / (wavelength * sensor_distance))
    field = phase @ pupil @ phase.T
    intensity = np.abs(field) ** 2
    return intensity / intensity.sum()


def kernel_radius_px(pupil_f_number: float, wavelength: float, pixel_pitch: float, rings: float = 8.0,
                     minimum: int = 2) -> int:
    """A kernel radius covering ``rings`` Airy radii of the pupil's bounding aperture."""
    airy = 1.22 * wavelength * pupil_f_number
    return max(minimum, int(np.ceil(rings * airy / pixel_pitch)))
