"""``optisim infer``: run a trained network on an event recording, window by window."""

from __future__ import annotations

import argparse

from . import _checks as checks

ORDER = 65


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "infer",
        help="run a trained network (run directory or .onnx) on an event recording: depth per window",
        description="Cut RECORDING (any format optisim reads: .raw EVT 3.0/2.x, .dat, .aedat4, .h5, .csv, .npz) "
        "into windows as the network was trained, run it, and write depth/NNNNN.png (16-bit, mm), optionally "
        ".exr (m), preview.gif (events beside depth), timing.csv and infer.json into --out.",
    )
    p.add_argument("recording", help="event file")
    p.add_argument("--model", required=True, help="training run directory (torch) or exported .onnx file")
    p.add_argument("--out", required=True, help="output folder (written whole on success)")
    checks.add_overwrite(p)
    p.add_argument("--window", type=checks.number(0.0, low_open=True, what="seconds"), default=0.05, help="accumulation time dT, seconds (default: 0.05)")
    p.add_argument("--start", type=checks.number(0.0, what="seconds"), default=None, help="first window's start, seconds after the recording's "
                   "start (DSEC's t_offset, else the first event)")
    p.add_argument("--end", type=checks.number(0.0, low_open=True, what="seconds"), default=None, help="stop before this time, seconds after the recording's start")
    p.add_argument("--format", default=None, metavar="FORMAT", help="format of the recording (default: from the "
                   "suffix and header)")
    p.add_argument("--sensor", default=None, metavar="PRESET", help="the recording camera's preset (imx636, "
                   "davis346, dvxplorer, full, small) for its pixel pitch (default: the preset of its size)")
    p.add_argument("--pixel-pitch", type=float, default=None, metavar="UM", help="the recording sensor's pixel "
                   "pitch in micrometres (instead of --sensor)")
    p.add_argument("--sensor-size", default=None, metavar="WxH", help="sensor size for files that do not state it")
    p.add_argument("--exr", action="store_true", help="also write float32 EXR depth in metres")
    p.add_argument("--no-png", action="store_true", help="do not write the 16-bit PNG depth")
    p.add_argument("--no-preview", action="store_true", help="do not write preview.gif")
    p.add_argument("--threads", type=checks.threads, default=None,
                   help="CPU threads of the network, 1 to this machine's cores (default: the runtime's)")
    p.set_defaults(func=run_infer)


def run_infer(args: argparse.Namespace) -> int:
    import sys

    from ..infer import InferSettings, infer_recording
    from ..io import check_output_folder
    from .convert import parse_size

    check_output_folder(args.out, overwrite=args.overwrite)  # before the network loads
    settings = InferSettings(window=args.window, start=args.start, end=args.end, png=not args.no_png,
                             exr=args.exr, preview=not args.no_preview)
    s = infer_recording(args.recording, args.model, args.out, settings, in_format=args.format, sensor=args.sensor,
                        pixel_pitch_um=args.pixel_pitch, sensor_size=parse_size(args.sensor_size),
                        threads=args.threads, progress=sys.stderr.isatty(), overwrite=args.overwrite)
    if s["trained_frame"] is None:
        print("note: the network's training camera is unknown (an ONNX file, or its training set is gone): "
              "its frames are the sensor's own pixels")
    if s["trained_window_s"] is not None and abs(s["trained_window_s"] - args.window) > 1e-9:
        print(f"note: the network was trained on {s['trained_window_s'] * 1e3:g} ms windows, these are "
              f"{args.window * 1e3:g} ms (Remark 2: keep speed x window as in training)")
    print(f"{args.out}: {s['windows']} windows of {args.window * 1e3:g} ms, {s['events']} events "
          f"({s['format']} {s['sensor'][0]} x {s['sensor'][1]} -> {s['frame'][0]} x {s['frame'][1]} "
          f"{s['representation']}, {s['engine']}) in {s['seconds']:.2f} s: {s['windows_per_second']:.1f} windows/s, "
          f"{s['ms_per_window_median']:.1f} ms per window")
    return 0
