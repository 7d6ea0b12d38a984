"""``optisim infer`` end to end: windows per second on one CPU core at 320 x 180 and 1280 x 720.

    .venv/bin/python benchmarks/infer.py [--windows 100 100 20] [--exr]

For each case, the network of a recipe (at 320 x 180 ``nightsight_small``, the small camera's,
whose first level runs at full resolution, and ``nightsight``, whose stem halves it; at
1280 x 720 ``nightsight``; weights untrained, which costs the same) is exported to ONNX,
an EVT 3.0 recording of ``--windows`` 50 ms windows of sparse dot-like events (0.05 events
per pixel per window, in blobs) is written, and ``optisim infer REC --model M.onnx
--threads 1`` runs on it as a user runs it (reading, event frames, network, 16-bit PNG
and the preview GIF, timing.csv), pinned to one core. Printed: the command's own windows/s
(its loop, without interpreter start-up), the wall time of the whole command, and the
anchor measured in the same run: the network alone in onnxruntime on one thread (best of 5),
the ceiling any inference loop could reach. ``--exr`` adds the float EXR depth map of
each window (``infer --exr``), written into the output folder as it is built.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from timing import best_seconds

REPO = Path(__file__).resolve().parents[1]
CASES = [("320x180", 180, 320, "nightsight_small"), ("320x180", 180, 320, "nightsight"),
         ("1280x720", 720, 1280, "nightsight")]


def recording(path: Path, height: int, width: int, windows: int, seed: int = 0) -> int:
    """Blobs of events (a dot pattern's rings), ~0.05 events per pixel per 50 ms window."""
    from optisim.events import Events
    from optisim.events.formats import create_events

    rng = np.random.default_rng(seed)
    per_window = int(0.05 * height * width)
    total = 0
    with create_events(path, height, width) as sink:
        for i in range(windows):
            cx = rng.integers(0, width, per_window // 20)
            cy = rng.integers(0, height, per_window // 20)
            x = np.clip(np.repeat(cx, 20) + rng.integers(-3, 4, per_window // 20 * 20), 0, width - 1)
            y = np.clip(np.repeat(cy, 20) + rng.integers(-3, 4, len(x)), 0, height - 1)
            t = np.sort(i * 50_000 + rng.integers(0, 50_000, len(x)))
            sink.append(Events(x.astype(np.uint16), y.astype(np.uint16), t.astype(np.int64),
                               rng.integers(0, 2, len(x)).astype(np.uint8)))
            total += len(x)
    return total


def network_alone_ms(onnx: Path, height: int, width: int) -> float:
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    session = onnxruntime.InferenceSession(str(onnx), options, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).poisson(0.05, (1, 1, height, width)).astype(np.float32)
    return best_seconds(lambda: session.run(None, {"event_frame": x}), 5) * 1e3


def main() -> None:
    from optisim.train.config import load_train_config
    from optisim.train.export import export_model
    from optisim.train.model import DepthNet

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, nargs=3, default=[100, 100, 20],
                        help="windows of each case (320x180 small, 320x180 nightsight, 1280x720)")
    parser.add_argument("--exr", action="store_true", help="also write each window's EXR depth map")
    args = parser.parse_args()
    core = sorted(os.sched_getaffinity(0))[0]
    print(f"load average {os.getloadavg()[0]:.1f}; pinned to core {core}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for (size, h, w, recipe), windows in zip(CASES, args.windows):
            name = f"{size} {recipe}"
            config = load_train_config(recipe)
            onnx = export_model(DepthNet(config.model), tmp / f"{recipe}-{size}.onnx").path
            rec = tmp / f"{recipe}-{size}.raw"
            n_events = recording(rec, h, w, windows)
            start = time.perf_counter()
            subprocess.run(["taskset", "-c", str(core), sys.executable, "-m", "optisim.cli", "infer", str(rec),
                            "--model", str(onnx), "--threads", "1", "--out", str(tmp / f"out-{recipe}-{size}"),
                            *(["--exr"] if args.exr else [])],
                           check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
            wall = time.perf_counter() - start
            info = json.loads((tmp / f"out-{recipe}-{size}" / "infer.json").read_text())
            with (tmp / f"out-{recipe}-{size}" / "timing.csv").open() as fh:
                rows = list(csv.DictReader(fh))
            part = {k: float(np.median([float(r[f"{k}_ms"]) for r in rows])) for k in ("frame", "network", "write")}
            alone = network_alone_ms(onnx, h, w)
            print(f"{name}: {info['windows']} windows, {n_events:,} events: {info['windows_per_second']:.1f} windows/s "
                  f"({info['ms_per_window_median']:.1f} ms median per window: frame {part['frame']:.1f}, network "
                  f"{part['network']:.1f}, writing {part['write']:.1f}; command wall {wall:.1f} s); "
                  f"network alone {alone:.1f} ms = {1e3 / alone:.1f} windows/s")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
