"""Minutes of ``optisim bench apertures --quick`` (or ``--medium``) end to end, as a user runs
it: the command in a fresh process, every core, report written.

Target: ``--quick``, 6 apertures x 3 focus distances, at most 15 minutes on 2 CPU cores, the
training seeds included (issues #12 and #16). ``--medium``, the six at one focus distance, has
no target (README: 12.4 minutes on the latest installation). Prints each configuration's line
as it finishes, the total, and the machine's load before and after (a loaded machine slows
every figure). Cold: the banks are
built in a fresh cache, as on a first run. ``--keep DIR`` keeps the benchmark folder (its
report, and a cache that ``design aperture --bench-out DIR`` reuses); by default it is removed.

    .venv/bin/python benchmarks/bench_apertures.py [--settings quick|medium] [--apertures w,zhou1]
        [--focus 0.5] [--seeds 2] [--learned-sensor small|crop] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SETTINGS = ("quick", "medium")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", choices=SETTINGS, default="quick")
    parser.add_argument("--apertures", default="pinhole,open,zhou1,zhou2,levin,w")
    parser.add_argument("--focus", default=None, help="focus distances (default 0.25,0.5,0.75; 0.5 with medium)")
    parser.add_argument("--seeds", default=None, help="training seeds (the settings' default when omitted)")
    parser.add_argument("--workers", default=str(os.cpu_count() or 1))
    parser.add_argument("--learned-sensor", choices=("small", "crop"), default="small")
    parser.add_argument("--keep", type=Path, default=None, help="benchmark folder to keep (must not exist yet)")
    args = parser.parse_args()
    if args.keep is not None and args.keep.exists():
        parser.error(f"--keep {args.keep}: exists; choose a new folder")
    focus = args.focus or ("0.5" if args.settings == "medium" else "0.25,0.5,0.75")
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "bench"
        cmd = [sys.executable, "-m", "optisim.cli", "bench", "apertures", f"--{args.settings}",
               "--apertures", args.apertures, "--focus", focus, "--out", str(out), "--workers", args.workers]
        if args.seeds:
            cmd += ["--seeds", args.seeds]
        if args.learned_sensor != "small":
            cmd += ["--learned-sensor", args.learned_sensor]
        print(" ".join(cmd[2:]))
        start = time.perf_counter()
        env = {**os.environ, "TQDM_DISABLE": "1", "OPTISIM_CACHE": str(Path(tmp) / "cache")}
        subprocess.run(cmd, check=True, env=env)
        wall = time.perf_counter() - start
    configs = len(args.apertures.split(",")) * len(focus.split(","))
    target = "; target 15 min for 18 on 2 cores" if args.settings == "quick" else ""
    print(f"{configs} configurations in {wall / 60:.1f} min ({wall / configs:.0f} s each with {args.workers} "
          f"workers){target}")
    print(f"load average before {load[0]:.1f}, after {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
