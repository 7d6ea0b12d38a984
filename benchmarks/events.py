"""Event emulator throughput: frames/s and million events/s.

Input: the dot pattern of the projector seen through the open mask (discs of the
blur diameter, intensity 1 on an unlit background of exact zeros) sliding 0.5 px
per frame, as the rocking camera sees it, at 346 x 260 (8 px discs) and
1280 x 720 (30 px discs, the blur at 1 m of the paper's camera). Two densities:
``dense``, dots 3 diameters apart (a tenth of the pixels lit; every edge pixel
crossing from dark to lit fires ~28 events, so about a third of all pixels' worth
of events per frame), and ``sparse``, 6 diameters apart. Each emulator is measured
on the same frames, presets ``clean`` and ``default``, on the CPU with each torch
thread count given, and on CUDA when there is one.

Anchor: v2e (Delbruck, Hu & He 2021), the most used Python emulator, run on the same
frames in the same run when ``--v2e-python`` names a Python that can import its
``v2ecore`` package (it is not a dependency of this project). Its clean settings
are used (thresholds 0.2, no noise, no low-pass, no refractory period), and the
frames are scaled by 255 to its 8-bit intensity convention.

    .venv/bin/python benchmarks/events.py [--frames 100] [--threads 1 2] [--v2e-python PATH]

OpenMP threads are set to sleep rather than spin while waiting
(``OMP_WAIT_POLICY=PASSIVE`` unless set): on a machine shared with other work, a
spinning thread that loses its core stalls every parallel step, and two-thread
figures then measure the neighbours, not the code.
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

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch is imported (see above)

import numpy as np  # noqa: E402

SIZES = {"346x260": (260, 346, 8.0), "1280x720": (720, 1280, 30.0)}
SPEED = 0.5  # pixels per frame
FRAME_RATE = 2000.0  # frames per second of the sequence (0.5 ms apart)


DENSITIES = {"dense": 3.0, "sparse": 6.0}  # dot spacing in diameters


def dot_frames(height: int, width: int, diameter: float, n: int, spacing: float = 3.0, seed: int = 0) -> np.ndarray:
    """``n`` frames of discs sliding ``SPEED`` px per frame (float32, 0 background)."""
    rng = np.random.default_rng(seed)
    pad = int(np.ceil(SPEED * n)) + int(diameter) + 2
    spacing = spacing * diameter
    n_dots = int((height + 2 * pad) * (width + 2 * pad) / spacing**2)
    cy = rng.uniform(-pad, height + pad, n_dots)
    cx = rng.uniform(-pad, width + pad, n_dots)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    out = np.zeros((n, height, width), np.float32)
    r = diameter / 2
    for i in range(n):
        frame = out[i]
        for x, y in zip(cx - SPEED * i, cy + 0.2 * SPEED * i):
            x0, x1 = max(0, int(x - r - 2)), min(width, int(x + r + 3))
            y0, y1 = max(0, int(y - r - 2)), min(height, int(y + r + 3))
            if x0 >= x1 or y0 >= y1:
                continue
            d = np.hypot(xx[y0:y1, x0:x1] - x, yy[y0:y1, x0:x1] - y)
            frame[y0:y1, x0:x1] = np.maximum(frame[y0:y1, x0:x1], np.clip(r + 0.5 - d, 0, 1))  # 1 px edge
    return out


def time_optisim(frames: np.ndarray, preset: str, device: str, repeats: int = 3) -> tuple[float, int]:
    """Best wall time of ``repeats`` runs over all frames, and the event count."""
    import torch

    from optisim.events import EmulatorConfig, EventEmulator

    cfg = EmulatorConfig.preset(preset)
    h, w = frames.shape[1:]
    source = torch.from_numpy(frames).to(device) if device != "cpu" else frames
    best, count = float("inf"), 0
    for _ in range(repeats):
        emu = EventEmulator(cfg, h, w, seed=0, device=device)
        emu.reset(source[0], 0.0)
        if device != "cpu":
            torch.cuda.synchronize()
        start = time.perf_counter()
        count = 0
        for i in range(1, len(frames)):
            count += len(emu.feed(source[i], i / FRAME_RATE))
        best = min(best, time.perf_counter() - start)
    return best, count


V2E_RUNNER = r"""
import json, sys, time
import numpy as np, torch
torch.set_num_threads(int(sys.argv[3]))
from v2ecore.emulator import EventEmulator
frames = np.load(sys.argv[1]) * 255.0
rate = float(sys.argv[2])
best, count = float("inf"), 0
for _ in range(int(sys.argv[4])):
    emu = EventEmulator(pos_thres=0.2, neg_thres=0.2, sigma_thres=0.0, cutoff_hz=0.0, leak_rate_hz=0.0,
                        shot_noise_rate_hz=0.0, refractory_period_s=0.0, device="cpu",
                        output_width=frames.shape[2], output_height=frames.shape[1])
    emu.generate_events(frames[0], 0.0)
    start = time.perf_counter()
    count = 0
    for i in range(1, len(frames)):
        ev = emu.generate_events(frames[i], i / rate)
        count += 0 if ev is None else len(ev)
    best = min(best, time.perf_counter() - start)
print(json.dumps({"seconds": best, "events": count}))
"""


def time_v2e(python: str, frames: np.ndarray, threads: int, repeats: int) -> tuple[float, int] | str:
    """v2e's time on ``frames`` in its own interpreter, or why it could not run."""
    if not Path(python).exists():
        return f"no Python at {python}"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.npy"
        np.save(path, frames)
        proc = subprocess.run([python, "-c", V2E_RUNNER, str(path), str(FRAME_RATE), str(threads), str(repeats)],
                              capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        return f"v2e failed: {lines[-1] if lines else 'exit ' + str(proc.returncode)}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    return result["seconds"], result["events"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=100, help="frames per sequence (default 100)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch CPU threads (default 1 2)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per optisim measurement, best kept (default 3)")
    parser.add_argument("--v2e-python", default=os.environ.get("OPTISIM_V2E_PYTHON", "/tmp/v2e-venv/bin/python"),
                        help="a Python that can import v2e's v2ecore, for the anchor")
    parser.add_argument("--sizes", nargs="+", choices=list(SIZES), default=list(SIZES))
    parser.add_argument("--densities", nargs="+", choices=list(DENSITIES), default=list(DENSITIES))
    args = parser.parse_args()

    import torch

    cuda = torch.cuda.is_available()
    print(f"torch {torch.__version__}, CUDA {'yes' if cuda else 'no'}, OMP_WAIT_POLICY="
          f"{os.environ['OMP_WAIT_POLICY']}; {args.frames} frames per sequence, dots sliding {SPEED} px/frame; "
          f"best of {args.repeats} runs (v2e: 1 run)")
    print(f"{'size':>9} {'scene':>6} {'emulator':>16} {'device':>9} {'frames/s':>9} {'Mev/s':>7} {'ev/frame':>9}")

    def row(size, scene, name, device, seconds, count):
        fps = (args.frames - 1) / seconds
        print(f"{size:>9} {scene:>6} {name:>16} {device:>9} {fps:9.0f} {count / seconds / 1e6:7.2f} "
              f"{count / (args.frames - 1):9.0f}")
        return fps

    for size in args.sizes:
        h, w, diameter = SIZES[size]
        for scene in args.densities:
            frames = dot_frames(h, w, diameter, args.frames, DENSITIES[scene])
            for threads in args.threads:
                torch.set_num_threads(threads)
                cpu = f"cpu x{threads}"
                fps = {}
                for preset in ("clean", "default"):
                    fps[preset] = row(size, scene, f"optisim {preset}", cpu, *time_optisim(frames, preset, "cpu",
                                                                                            args.repeats))
                v2e = time_v2e(args.v2e_python, frames, threads, 1)
                if isinstance(v2e, str):
                    print(f"{size:>9} {scene:>6} {'v2e clean':>16} {cpu:>9}  anchor not measured: {v2e}")
                else:
                    anchor = row(size, scene, "v2e clean", cpu, *v2e)
                    print(f"{size:>9} {scene:>6} {'ratio':>16} {cpu:>9}  optisim clean / v2e clean = "
                          f"{fps['clean'] / anchor:.1f}x")
            if cuda:
                for preset in ("clean", "default"):
                    row(size, scene, f"optisim {preset}", "cuda", *time_optisim(frames, preset, "cuda", args.repeats))
    return 0


if __name__ == "__main__":
    sys.exit(main())
