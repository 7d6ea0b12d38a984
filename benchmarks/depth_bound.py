"""The depth bound of each mask under other image priors than the 1/f law (README, Results,
"The depth bound in the design").

The design's bound (``differentiable.depth_bound``) is the mean over neighbouring wall
depths of dZ / sqrt(J), J Levin et al.'s symmetric KL divergence between the image
distributions of two PSFs under a Gaussian prior of power spectrum P. The benchmark's
criteria take P as 1/|nu|^2, natural images. The networks see projected dots: a random
dot pattern is white (times the dot's own spectrum), and its change under motion, what an
event frame holds, is |nu|^2 times that. Here the bound of each mask under the three, at
sensor noise 0.01 (the criteria's), 0.1 and 0.3, on the analytic PSFs at the design's twelve
wall depths (even in 1/Z over 0.5-2.8 m, Z_f = 0.5 m, the small sensor's pitch): whether
the order of the masks changes with the prior.

    .venv/bin/python benchmarks/depth_bound.py [--masks far12.svg w levin ...] [--dot-sigma 0.7]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from optisim.apertures import load_aperture
from optisim.design import criteria
from optisim.design.run import BenchSettings
from optisim.render.psf import PSFSpec, analytic_psf, aperture_raster

FAR12 = str(Path(__file__).resolve().parent.parent / "apertures" / "designed" / "far12.svg")


def priors(size: int, dot_sigma: float) -> dict[str, np.ndarray]:
    """Unit-mean power spectra on the PSF patch's FFT grid."""
    nu = criteria.frequencies(size)
    dot = np.exp(-(2 * np.pi * dot_sigma * nu) ** 2)  # a Gaussian dot's power spectrum
    spectra = {"1/f^2": criteria.one_over_f_prior(size), "dots": dot, "moving dots": nu**2 * dot}
    return {k: v / v.mean() for k, v in spectra.items()}


def bound(psfs: list[np.ndarray], depths: np.ndarray, noise: float, prior: np.ndarray) -> float:
    """Mean over neighbouring depths of dZ / sqrt(J), metres."""
    j = []
    for a, b in zip(psfs[:-1], psfs[1:]):
        sa, sb = criteria.image_spectrum(a, noise, prior), criteria.image_spectrum(b, noise, prior)
        j.append(0.5 * np.sum(sa / sb + sb / sa - 2.0))
    return float(np.mean(np.diff(depths) / np.sqrt(j)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--masks", nargs="+", default=[FAR12, "w", "levin", "open", "zhou1", "zhou2"])
    parser.add_argument("--dot-sigma", type=float, default=0.7, help="the dot's Gaussian sigma, pixels")
    parser.add_argument("--size", type=int, default=65, help="PSF patch, pixels")
    args = parser.parse_args()
    settings = BenchSettings.medium()
    depths = 1.0 / np.linspace(1 / 0.5, 1 / 2.8, 12)
    spectra = priors(args.size, args.dot_sigma)
    noises = (settings.noise, 0.1, 0.3)
    print(f"depth bound in cm, mean over the {len(depths) - 1} pairs of {', '.join(f'{d:.2f}' for d in depths)} m")
    print(f"{'mask':10s} " + " | ".join(f"{k} at noise {n:g}" for n in noises for k in spectra))
    rows = {}
    for name in args.masks:
        aperture = load_aperture(name)
        camera = settings.camera.with_focus(0.5).with_mask_diameter(aperture.frame_diameter_mm * 1e-3)
        spec = PSFSpec(camera, size=args.size)
        mask = aperture_raster(aperture, spec, depths)
        psfs = [analytic_psf(mask, spec, d) for d in depths]
        rows[aperture.name] = [100 * bound(psfs, depths, n, p) for n in noises for p in spectra.values()]
        print(f"{aperture.name[:10]:10s} " + " ".join(f"{v:8.2f}" for v in rows[aperture.name]), flush=True)
    best = [min(rows, key=lambda m: rows[m][i]) for i in range(len(noises) * len(spectra))]
    print("lowest bound: " + ", ".join(f"{k} at {n:g}: {b}" for (n, k), b in
                                        zip([(n, k) for n in noises for k in spectra], best)))


if __name__ == "__main__":
    main()
