"""The design optimiser's event surrogate against the event emulator.

Renders the sharp walls of the design (Mitsuba, pinhole, on the bank's sub-pixels),
codes them through a mask as the bank does, and compares the expected counts
(``sum_t |dL| / C``) with the emulator's events on the same frames, per sensor preset:
Pearson correlation per pixel and over 5 x 5 px, and the ratio of the totals.

    .venv/bin/python benchmarks/surrogate.py [--aperture w] [--depths 4] [--spp 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from optisim.design.optimise import DesignSettings, sharp_walls, surrogate_agreement, wall_recipe
from optisim.events import EmulatorConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--aperture", default="w")
    parser.add_argument("--depths", type=int, default=4, help="wall depths, even in 1/Z over 0.5-2.5 m")
    parser.add_argument("--spp", type=int, default=8, help="light paths per pixel of the sharp walls")
    args = parser.parse_args()
    recipe = wall_recipe(DesignSettings(depth_count=args.depths, phases=1, sharp_spp=args.spp), args.aperture)
    t0 = time.perf_counter()
    sharp, depths, times = sharp_walls(recipe, with_times=True)
    print(f"{len(depths)} walls of {sharp[0].shape[1]} frames on {sharp[0].shape[-1]} x {sharp[0].shape[-2]} "
          f"sub-pixels in {time.perf_counter() - t0:.1f} s")
    for preset in ("default", "clean"):
        tuned = dataclasses.replace(recipe, events=EmulatorConfig.preset(preset))
        a = surrogate_agreement(tuned, args.aperture, sharp, depths, times)
        print(f"{preset:8s} Pearson per pixel {a['pearson_pixel']:.3f}, over 5 x 5 px {a['pearson_5x5']:.3f}; "
              f"expected / emulated events {a['total_ratio']:.2f} ({a['emulated_events']:.0f} emulated); per wall "
              + ", ".join(f"{d:.2f} m {r:.2f}" for d, r in zip(a["depths_m"], a["depth_ratios"])))


if __name__ == "__main__":
    main()
