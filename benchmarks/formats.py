"""Event-file read speed per format, in million events per second, on one CPU core.

    .venv/bin/python benchmarks/formats.py [--events 10000000] [--repeats 3]

A random 1280 x 720 stream (the IMX636's size) of ``--events`` events over 10 s is written
once in every format optisim writes; each file is then read end to end through
:func:`optisim.events.formats.open_events` (decoding plus conversion to optisim's
``Events`` chunks, as ``optisim infer`` and ``optisim convert`` read), best of
``--repeats``. The process is pinned to one core.

Anchors, measured on the same files in the same run: faery's own decoder iterated bare
(its packets, no conversion), the library optisim reads through; and evlib's loader for
the formats it reads correctly (EVT 3.0, DSEC HDF5). CSV is measured on a tenth of the
events. Last, ``optisim convert`` of the EVT 3.0 file to DSEC HDF5 end to end (the command
a user runs, writing included).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from optisim.events import Events
from optisim.events.formats import FORMATS, create_events, open_events
from timing import best_seconds

W, H = 1280, 720


def stream(n: int, span_us: int = 10_000_000, seed: int = 0) -> Events:
    rng = np.random.default_rng(seed)
    return Events(rng.integers(0, W, n).astype(np.uint16), rng.integers(0, H, n).astype(np.uint16),
                  np.sort(rng.integers(0, span_us, n)).astype(np.int64), rng.integers(0, 2, n).astype(np.uint8))


def read_ours(path: Path) -> int:
    with open_events(path) as source:
        return sum(len(c) for c in source.chunks())


def read_faery(path: Path, fmt: str) -> int:
    from faery import file_decoder

    kind = {"evt3": "evt", "evt2": "evt", "dat": "dat", "aedat4": "aedat", "csv": "csv"}[fmt]
    return sum(len(p) for p in file_decoder.Decoder(path, file_type=kind, time_range_cache=None))


def read_evlib(path: Path) -> int:
    import evlib

    frame = evlib.load_events(str(path))
    frame = frame.collect() if hasattr(frame, "collect") else frame
    return len(frame)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=10_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    print(f"load average {os.getloadavg()[0]:.1f}; one core; {args.events:,} events at {W} x {H}")
    events = stream(args.events)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"{'format':8} {'events':>11} {'MB':>7} {'optisim M ev/s':>15} {'faery bare':>11} {'evlib':>7}")
        for fmt, spec in FORMATS.items():
            if not spec.writable:
                continue
            ev = events if fmt != "csv" else Events(*(getattr(events, k)[: len(events) // 10] for k in "xytp"))
            path = tmp / f"ev{spec.suffixes[0]}"
            with create_events(path, H, W, fmt) as sink:
                for lo in range(0, len(ev), 1 << 20):
                    sink.append(Events(*(getattr(ev, k)[lo:lo + (1 << 20)] for k in "xytp")))
            assert read_ours(path) == len(ev)
            def rate(read) -> float:  # M events/s, the first read timed too
                return len(ev) / best_seconds(read, args.repeats, warm_up=False) / 1e6

            ours = rate(lambda: read_ours(path))
            faery = f"{rate(lambda: read_faery(path, fmt)):11.1f}" if fmt not in ("dsec", "npz") else f"{'-':>11}"
            evlib = f"{rate(lambda: read_evlib(path)):7.1f}" if fmt in ("evt3", "dsec") else f"{'-':>7}"
            print(f"{fmt:8} {len(ev):11,} {path.stat().st_size / 1e6:7.1f} {ours:15.1f} {faery} {evlib}")
            if fmt == "evt3":
                raw = path.with_name("keep.raw")
                path.rename(raw)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "optisim.cli", "convert", str(tmp / "keep.raw"), str(tmp / "c.h5")],
                       check=True, capture_output=True)
        seconds = time.perf_counter() - start
        print(f"optisim convert evt3 -> dsec, end to end: {seconds:.2f} s, {len(events) / seconds / 1e6:.1f} M ev/s")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
