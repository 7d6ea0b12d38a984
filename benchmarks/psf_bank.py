"""Seconds per PSF and per bank at the CPU defaults: Mitsuba light tracing, 64 paths per
pixel, 129 x 129 px at the full sensor's 4.86 um pitch, diffraction included.

Target (the project's issue): the full grid of 6 apertures x 3 focus distances x 23
depths in at most 5 minutes on 2 CPU cores. Banks are rendered as ``optisim psf-bank``
does, one after another in one process (one render thread; see render.variant).

    .venv/bin/python benchmarks/psf_bank.py [--apertures w,zhou1] [--focus 0.5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from optisim.apertures import BUILTIN_APERTURES, load_aperture
from optisim.config import CameraConfig
from optisim.render.psf_bank import build_psf_bank, parse_depths
from optisim.render.variant import use_variant


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--apertures", default=",".join(BUILTIN_APERTURES))
    parser.add_argument("--focus", default="0.25,0.5,0.75")
    parser.add_argument("--depths", default="0.3:2.5:0.1")
    parser.add_argument("--size", type=int, default=129)
    parser.add_argument("--spp", type=int, default=64)
    args = parser.parse_args()
    variant = use_variant()
    apertures = [load_aperture(a) for a in args.apertures.split(",")]
    focuses = [float(f) for f in args.focus.split(",")]
    depths = parse_depths(args.depths)
    # warm-up: compile the kernels once (they are cached on disk afterwards)
    with tempfile.TemporaryDirectory() as tmp:
        build_psf_bank(apertures[0], CameraConfig(), depths[:1], Path(tmp) / "warm", size=args.size, spp=args.spp)
        times = []
        start = time.perf_counter()
        for aperture in apertures:
            for focus in focuses:
                t0 = time.perf_counter()
                build_psf_bank(aperture, CameraConfig.preset("full", focus_distance=focus), depths,
                               Path(tmp) / f"{aperture.name}_{focus}", size=args.size, spp=args.spp)
                times.append(time.perf_counter() - t0)
        total = time.perf_counter() - start
    count = len(times) * len(depths)
    print(f"variant {variant}, {len(apertures)} apertures x {len(focuses)} focus x {len(depths)} depths "
          f"at {args.size}x{args.size} px, {args.spp} spp")
    print(f"grid: {total:.1f} s for {count} PSFs ({total / 60:.2f} min; target 5 min, ratio {total / 300:.2f})")
    print(f"per PSF: {total / count:.3f} s;  per bank ({len(depths)} depths, files included): "
          f"{sum(times) / len(times):.2f} s mean, {min(times):.2f}-{max(times):.2f} s")


if __name__ == "__main__":
    main()
