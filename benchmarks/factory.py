"""Composed samples per second at both camera presets with 1 and 2 workers (their ratio is
the scaling efficiency), and seconds per rendered (end-to-end) sample.

The bank is built (or found in the cache) first and not timed: composition reads it.

    .venv/bin/python benchmarks/factory.py [--samples 32] [--rendered 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from optisim.factory.build import build_dataset
from optisim.factory.executors import LocalExecutor
from optisim.factory.recipe import load_recipe
from optisim.factory.rendered import render_sample


def timed_build(recipe, workers: int, out: Path) -> float:
    """Seconds to build ``recipe``, after a warm-up build on the same pool: the pool's
    start-up (imports, bank loading) is paid once per build, not per sample."""
    import dataclasses

    with LocalExecutor(workers) as executor:
        warm = dataclasses.replace(recipe, samples=2 * workers * recipe.shard_size)
        build_dataset(warm, out.with_name(out.name + "_warm"), executor, progress=False, log=lambda s: None)
        t0 = time.perf_counter()
        build_dataset(recipe, out, executor, progress=False, log=lambda s: None)
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=64, help="composed samples per timed build")
    parser.add_argument("--rendered", type=int, default=2, help="rendered samples to time")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for preset in ("small", "full"):
            sets = [f"camera.preset={preset!r}".replace("'", '"'), f"samples={args.samples}",
                    f"shard_size={max(1, args.samples // 8)}", "bank.depth_count=6", "bank.phases=1"]
            recipe = load_recipe("quick", sets)
            timed_build(recipe, 1, Path(tmp) / f"warm_{preset}")  # renders or loads the bank
            rates = {}
            for workers in (1, 2):
                rates[workers] = args.samples / timed_build(recipe, workers, Path(tmp) / f"{preset}_{workers}")
            print(f"composed {preset:>5} {recipe.camera.sensor.width}x{recipe.camera.sensor.height}: "
                  f"{rates[1]:.1f} samples/s with 1 worker, {rates[2]:.1f} with 2; "
                  f"scaling efficiency {rates[2] / (2 * rates[1]):.2f}")
    recipe = load_recipe("box_obstacle_eval")
    t0 = time.perf_counter()
    for i in range(args.rendered):
        render_sample(recipe, i * 10)
    per = (time.perf_counter() - t0) / args.rendered
    print(f"rendered (box benchmark, {recipe.camera.sensor.width}x{recipe.camera.sensor.height}, "
          f"{recipe.render.spp} spp, one worker): {per:.1f} s per sample")


if __name__ == "__main__":
    main()
