"""Minutes of ``optisim design aperture`` end to end, as a user runs it: the command in a
fresh process with a fresh cache (the sharp walls and the benchmark's banks rendered), every
file written.

Target (issue #17): the CPU defaults, with their ``--bench quick`` beside the six masks,
within 30 minutes on 2 cores. Prints the design's own minutes (design.json), the whole
command's, and the machine's load before and after (a loaded machine slows every figure).

    .venv/bin/python benchmarks/design_aperture.py [--no-bench] [--keep DIR] [-- ARGS...]

ARGS after ``--`` are passed to the command (``--init random --steps 800``, ``--seed 1``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_MIN = 30.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-bench", action="store_true", help="time the design alone")
    parser.add_argument("--keep", type=Path, default=None, help="design folder to keep (must not exist yet)")
    parser.add_argument("args", nargs="*", help="further arguments of design aperture (after --)")
    args = parser.parse_args()
    if args.keep is not None and args.keep.exists():
        parser.error(f"--keep {args.keep}: exists; choose a new folder")
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "design"
        cmd = [sys.executable, "-m", "optisim.cli", "design", "aperture", "--focus", "0.5", "--depths", "0.5:2.5",
               "--out", str(out), *(["--no-bench"] if args.no_bench else []), *args.args]
        print(" ".join(cmd[2:]))
        env = {**os.environ, "TQDM_DISABLE": "1", "OPTISIM_CACHE": str(Path(tmp) / "cache")}
        start = time.perf_counter()
        subprocess.run(cmd, check=True, env=env)
        wall = time.perf_counter() - start
        design = json.loads((out / "design.json").read_text())
    steps = design["settings"]["warmup_steps"] + design["settings"]["steps"]
    print(f"optimisation {design['seconds'] / 60:.1f} min ({steps} steps, {design['seconds'] / steps:.2f} s each); "
          f"the command {wall / 60:.1f} min{'' if args.no_bench else f'; target {TARGET_MIN:.0f} min with its bench'}")
    print(f"load average before {load[0]:.1f}, after {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
