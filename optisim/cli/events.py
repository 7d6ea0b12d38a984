"""``optisim events`` and ``optisim event-frames``: frames -> DSEC events -> event frames."""

from __future__ import annotations

import argparse

from . import _checks as checks

ORDER = 30

#: DSEC stores event times as unsigned 32-bit microseconds after ``t_offset``.
MAX_RECORDING_S = (2**32 - 1) / 1e6


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "events",
        help="emulate an event sensor on a frame sequence, write DSEC HDF5, EVT 3.0 RAW, AEDAT4, ...",
        description="Emulate an event sensor on linear-intensity frames: a .npz with frames (T,H,W) and t (T,) "
        "seconds, or a folder of EXR frames with timestamps.csv (file,t_s) as render-sequence writes.",
    )
    p.add_argument("input", help=".npz file or folder of EXR frames with timestamps.csv")
    p.add_argument("--out", required=True, help="output event file (.h5 DSEC layout, .raw EVT 3.0, .aedat4, ...)")
    p.add_argument("--format", default=None, choices=["dsec", "evt3", "evt2", "dat", "aedat4", "csv", "npz"],
                   help="output format (default: from the suffix of --out; see 'optisim convert --help')")
    p.add_argument("--preset", default="default",
                   help="sensor preset: clean, default, noisy, or a named sensor: imx636, davis346, dvxplorer "
                   "(default: default)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a sensor setting, e.g. --set refractory_period=0 (repeatable)")
    p.add_argument("--seed", type=checks.seed, default=0, help="seed of mismatch and noise, 0 to 2^32-1 (default: 0)")
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="torch device (default: cpu)")
    p.add_argument("--threads", type=checks.threads, default=1,
                   help="CPU threads of the emulator, 1 to this machine's cores (default: 1; another core compresses and writes "
                   "the file)")
    p.add_argument("--channel", default=None, help="EXR channel to read (default: the only one)")
    checks.add_overwrite(p, "an existing output file")
    checks.add_allow_large(p)
    p.set_defaults(func=run_events)

    q = sub.add_parser(
        "event-frames",
        help="turn an event file into the paper's event frames (.npy) with PNG previews",
        description="Cut an event file into consecutive windows and write one event frame per window: "
        "event_frames.npy (N, C, H, W) float32, windows.csv, and previews/NNNNN.png.",
    )
    q.add_argument("events", help="event file (DSEC layout HDF5)")
    q.add_argument("--window", type=checks.number(1e-6, what="seconds"), default=0.05,
                   help="accumulation time dT, seconds, at least 1e-6 (default: 0.05)")
    q.add_argument("--representation", choices=["count", "polarity", "voxel"], default="count",
                   help="count (the paper's), polarity (ON, OFF) or voxel grid (default: count)")
    q.add_argument("--bins", type=checks.integer(1, 1025), default=5,
                   help="temporal bins of the voxel grid, 1 to 1024 (default: 5)")
    q.add_argument("--width", type=checks.integer(1, 2**16), default=None,
                   help="sensor width in pixels, for files that do not record it (default: the file's)")
    q.add_argument("--height", type=checks.integer(1, 2**16), default=None,
                   help="sensor height in pixels, for files that do not record it (default: the file's)")
    q.add_argument("--out", required=True, help="output folder (absent or empty)")
    checks.add_overwrite(q)
    checks.add_allow_large(q)
    q.set_defaults(func=run_event_frames)


def run_events(args: argparse.Namespace) -> int:
    import json
    import os
    import sys

    # Idle OpenMP threads sleep rather than spin: a spinning thread that shares its core
    # with the file's compression (or another program) stalls every parallel step.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import numpy as np

    from ..config import apply_overrides, blame_overrides, to_dict
    from ..errors import OptisimError
    from ..events import EmulatorConfig
    from ..events.formats import create_events, format_of
    from ..events.inputs import open_frames
    from ..events.stream import to_microseconds
    from ..io import check_output_file
    from ..progress import progress

    check_output_file(args.out, overwrite=args.overwrite)
    out_format = format_of(args.out, args.format, writing=True)
    config = blame_overrides(lambda sets: EmulatorConfig.from_dict(apply_overrides({"preset": args.preset}, sets)),
                             args.overrides)
    frames = open_frames(args.input, args.channel)
    _check_recording(frames, args.allow_large)
    # torch takes seconds to import: only once the inputs and settings have passed
    import torch

    from ..events.pixel import EventEmulator

    torch.set_num_threads(args.threads)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise OptisimError("--device cuda: this torch build has no CUDA device; use --device cpu")
    bar = sys.stderr.isatty()  # a bar for people; logs and pipes get the summary line only
    emulator = EventEmulator(config, frames.height, frames.width, seed=args.seed, device=args.device)
    attrs = {"emulator_config": json.dumps(to_dict(config)), "preset": args.preset, "seed": args.seed,
             "source": str(frames.source), "frames": len(frames)}
    sequence = iter(frames)
    t0, first = next(sequence)
    emulator.reset(first, t0)
    n_on = n_total = 0
    with create_events(args.out, frames.height, frames.width, out_format, t_offset_us=to_microseconds(t0),
                       attrs=attrs) as writer:
        for t, frame in progress(sequence, total=len(frames) - 1, desc="events", unit="frame", enabled=bar):
            events = emulator.feed(frame, t)
            writer.append(events)
            n_total += len(events)
            n_on += int(np.count_nonzero(events.p))
        writer.close(to_microseconds(frames.times[-1]))
    print(f"{args.out}: {n_total} events ({n_on} ON, {n_total - n_on} OFF) from {len(frames)} frames "
          f"of {frames.width} x {frames.height}, {frames.times[-1] - t0:.6g} s, preset {args.preset}, {out_format}")
    return 0


def _check_recording(frames, allow_large: bool) -> None:
    """Refuse, before emulating, times not in seconds, or a recording too long for the format or limits."""
    import numpy as np

    from ..errors import OptisimError

    span = float(frames.times[-1] - frames.times[0])
    where = f"{frames.source}"
    step = float(np.median(np.diff(frames.times)))
    if span > MAX_RECORDING_S or step > 1.0:
        # frames are rendered microseconds to milliseconds apart: larger steps mean another unit
        raise OptisimError(f"{where}: t spans {span:.6g} s with a median step of {step:.3g} s; t must be seconds "
                           "(divide nanoseconds by 1e9, microseconds by 1e6)"
                           + (f", and an event file holds at most {MAX_RECORDING_S:.0f} s"
                              if span > MAX_RECORDING_S else ""))
    checks.check_limit("recording_s", span, allow_large, where)
    checks.check_limit("events_pixel_frames", len(frames) * frames.height * frames.width, allow_large,
                       f"{where}: {len(frames)} frames of {frames.width} x {frames.height}")


def _sensor_size(source, args: argparse.Namespace) -> tuple[int, int, str]:
    """(height, width, note): the file's, --width/--height, or the events' extent within the
    limit; ``note`` says when it is a guess."""
    from ..errors import OptisimError

    recorded = "width" in source.attrs and "height" in source.attrs
    if args.width is not None or args.height is not None:
        if args.width is None or args.height is None:
            raise OptisimError("--width/--height: give both, or neither to use the file's sensor size")
        if recorded and (args.width, args.height) != (source.width, source.height):
            raise OptisimError(f"--width {args.width} --height {args.height}: {source.path} records a "
                               f"{source.width} x {source.height} sensor; drop the options")
        height, width = args.height, args.width
        if not recorded and (source.width > width or source.height > height):  # the events' extent
            raise OptisimError(f"--width {width} --height {height}: {source.path} has events up to "
                               f"x = {source.width - 1}, y = {source.height - 1}, outside that sensor")
        return height, width, ""
    if not recorded:
        side = max(source.width, source.height)
        checks.check_limit("sensor_px", side, args.allow_large,
                           f"{source.path}: no sensor size recorded and events reach {source.width} x "
                           f"{source.height} (give --width and --height)")
        return source.height, source.width, (f"{source.path}: no sensor size recorded; using the events' extent "
                                             f"{source.width} x {source.height} (give --width/--height to set it)")
    return source.height, source.width, ""


def run_event_frames(args: argparse.Namespace) -> int:
    import sys

    from ..errors import OptisimError
    from ..events.dsec import EventFile
    from ..events.frames import channels
    from ..events.stream import to_microseconds
    from ..io import atomic_dir, check_output_folder

    if to_microseconds(args.window) < 1:
        raise OptisimError(f"--window must be at least 1 us, got {args.window}")
    step = to_microseconds(args.window)
    bar = sys.stderr.isatty()
    check_output_folder(args.out, overwrite=args.overwrite)
    with EventFile(args.events) as source:
        height, width, note = _sensor_size(source, args)
        span = source.t_end_us - source.t_offset_us
        n = max(1, -(-span // step))
        c = channels(args.representation, args.bins)
        what = f"{args.events}: {n} windows of {args.window:g} s x {c} channels x {width} x {height}"
        checks.check_limit("event_frames", n, args.allow_large, what)
        checks.check_limit("event_frames_bytes", 4 * n * c * height * width, args.allow_large, what)
        # one frame lives in memory at a time: its size is the hard bound (the stack is a file)
        checks.check_memory(4 * 4 * c * height * width, "one event frame")
        if note:
            print(note, file=sys.stderr)
        with atomic_dir(args.out, overwrite=args.overwrite) as out:
            _write_event_frames(source, out, args, n, c, height, width, step, bar)
    print(f"{args.out}: {n} event frames ({args.representation}, {c} x {height} x {width}) "
          f"of {args.window * 1e3:g} ms")
    return 0


def _write_event_frames(source, out, args, n: int, c: int, height: int, width: int, step: int, bar: bool) -> None:
    """event_frames.npy (a file-backed stack), windows.csv, previews/ and meta.json into ``out``."""
    import csv
    import json

    import numpy as np

    from ..events.frames import event_frame, save_preview
    from ..progress import progress

    stack = np.lib.format.open_memmap(out / "event_frames.npy", mode="w+", dtype=np.float32,
                                      shape=(n, c, height, width))
    (out / "previews").mkdir()
    with (out / "windows.csv").open("w", newline="") as fh:
        table = csv.writer(fh)
        table.writerow(["index", "t_start_s", "t_end_s", "events"])
        windows = progress(source.windows(args.window), total=n, desc="event frames", unit="frame", enabled=bar)
        for i, (start, events) in enumerate(windows):
            frame = event_frame(events, height, width, start / 1e6, args.window, args.representation, args.bins)
            stack[i] = frame
            save_preview(frame, out / "previews" / f"{i:05d}.png", args.representation)
            table.writerow([i, f"{start / 1e6:.6f}", f"{(start + step) / 1e6:.6f}", len(events)])
    stack.flush()
    del stack
    meta = {"events": str(args.events), "window_s": args.window, "representation": args.representation,
            "bins": args.bins if args.representation == "voxel" else None, "shape": [n, c, height, width]}
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
