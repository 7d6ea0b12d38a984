"""What flushing each output to the disk before its rename costs (README, Performance).

Every writer (``atomic_path``, ``atomic_dir``, ``staged``) fsyncs what it renames into
place and the folder it renames into. Timed here in one process, in a scratch folder on
the disk that holds the repository: a 200 kB file replaced in place (a shard, a cached
result) and a folder of 50 such files replacing its former self (a render's frames),
each with the flushes and, as the anchor measured in the same run, with ``os.fsync`` made
a no-op (what the writers did before). And a new folder of 2000 files each written through
``atomic_path``, as ``write_exr`` writes a sequence's frames or ``infer --exr``'s depth maps,
against the same files written plainly into it in the same run: inside a folder being built
a file is neither swept for nor flushed on its own, so what remains between the two is the
temporary name and its rename.

    .venv/bin/python benchmarks/durable_writes.py [--repeats 300]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from optisim.io import atomic_dir, atomic_path


def one_file(folder: Path, data: bytes, repeats: int) -> float:
    t = time.perf_counter()
    for i in range(repeats):
        with atomic_path(folder / f"shard-{i % 30:03d}.npz") as tmp:
            tmp.write_bytes(data)
    return (time.perf_counter() - t) / repeats


def one_folder(folder: Path, data: bytes, repeats: int, files: int = 50) -> float:
    t = time.perf_counter()
    for _ in range(repeats):
        with atomic_dir(folder / "frames") as tmp:
            for j in range(files):
                (tmp / f"{j:04d}.exr").write_bytes(data)
    return (time.perf_counter() - t) / repeats


def many_files(folder: Path, data: bytes, files: int, each_atomic: bool) -> float:
    t = time.perf_counter()
    with atomic_dir(folder / "depth") as tmp:
        for j in range(files):
            if each_atomic:
                with atomic_path(tmp / f"{j:05d}.exr") as part:
                    part.write_bytes(data)
            else:
                (tmp / f"{j:05d}.exr").write_bytes(data)
    return (time.perf_counter() - t) / files


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--files", type=int, default=2000)
    args = parser.parse_args()
    data = np.random.default_rng(0).bytes(200_000)
    flush = os.fsync
    rows = []
    for label, fsync in (("no flush (anchor)", lambda fd: None), ("flushed", flush)):
        os.fsync = fsync
        try:
            with tempfile.TemporaryDirectory(dir=Path(__file__).resolve().parent.parent) as d:
                rows.append((label, one_file(Path(d), data, args.repeats),
                             one_folder(Path(d), data, max(1, args.repeats // 30))))
        finally:
            os.fsync = flush
    for label, file_s, folder_s in rows:
        print(f"{label:18s}: one 200 kB file {1e3 * file_s:6.2f} ms, a folder of 50 {1e3 * folder_s:6.1f} ms")
    (_, a, b), (_, c, d) = rows
    print(f"the flushes add {1e3 * (c - a):.2f} ms per file replaced and {1e3 * (d - b) / 50:.2f} ms per file "
          f"of a folder (load {' '.join(f'{x:.2f}' for x in os.getloadavg())})")
    with tempfile.TemporaryDirectory(dir=Path(__file__).resolve().parent.parent) as d:
        small = data[:20_000]
        plain = many_files(Path(d), small, args.files, each_atomic=False)
        atomic = many_files(Path(d), small, args.files, each_atomic=True)
    print(f"a new folder of {args.files} files of 20 kB, flushed at its swap: {1e3 * plain:.3f} ms per file "
          f"written plainly (anchor), {1e3 * atomic:.3f} ms per file each through atomic_path "
          f"(load {' '.join(f'{x:.2f}' for x in os.getloadavg())})")


if __name__ == "__main__":
    main()
