"""``optisim convert``: an event file from one format into another (DSEC, EVT, DAT, AEDAT4, CSV, .npz)."""

from __future__ import annotations

import argparse

from . import _checks as checks

ORDER = 32


FORMAT_NAMES = "dsec, evt3, evt2, evt21 (read only), dat, aedat4, csv, npz"
"""As in optisim.events.formats.FORMATS (not imported here: it would load numpy and h5py for --help)."""


def register(sub: argparse._SubParsersAction) -> None:
    names = FORMAT_NAMES
    p = sub.add_parser(
        "convert",
        help="convert an event file between DSEC HDF5, Prophesee RAW/DAT, AEDAT4, CSV and .npz",
        description=f"Copy the events of IN into a new file OUT, streaming. Formats ({names}) follow the "
        "suffixes (.h5, .raw, .dat, .aedat4, .csv, .npz; a .raw written is EVT 3.0) unless named.",
    )
    p.add_argument("input", metavar="IN", help="event file to read")
    p.add_argument("output", metavar="OUT", help="event file to write (complete or not at all)")
    checks.add_overwrite(p, "an existing OUT file")
    p.add_argument("--format", dest="out_format", default=None, metavar="FORMAT",
                   help=f"format of OUT ({names}; default: from its suffix)")
    p.add_argument("--in-format", default=None, metavar="FORMAT", help="format of IN (default: from its suffix "
                   "and header)")
    p.add_argument("--sensor-size", default=None, metavar="WxH",
                   help="sensor size for inputs that do not state it (CSV without sizes), e.g. 1280x720")
    p.add_argument("--start", type=checks.number(0.0, what="seconds"), default=None, help="first time to copy, seconds after the recording's start "
                   "(DSEC's t_offset, else the first event)")
    p.add_argument("--end", type=checks.number(0.0, low_open=True, what="seconds"), default=None, help="time to stop before, seconds after the recording's start")
    p.set_defaults(func=run_convert)


def parse_size(text: str | None):
    """``"1280x720"`` -> (1280, 720)."""
    from ..errors import OptisimError

    if text is None:
        return None
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit() or int(w) < 1 or int(h) < 1:
        raise OptisimError(f"--sensor-size {text!r}: expected WIDTHxHEIGHT, e.g. 1280x720")
    return int(w), int(h)


def run_convert(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from ..errors import OptisimError
    from ..events.formats import convert, format_of, open_events
    from ..events.stream import to_microseconds
    from ..io import check_output_file

    out_format = format_of(args.output, args.out_format, writing=True)  # fail before reading anything
    if Path(args.input).resolve() == Path(args.output).resolve():
        raise OptisimError(f"{args.output}: is the input; write the conversion to another file")
    check_output_file(args.output, overwrite=args.overwrite, option="OUT")
    if args.end is not None and args.end <= (args.start or 0):
        raise OptisimError(f"--end {args.end} must be after --start {args.start or 0}")
    began = time.perf_counter()
    with open_events(args.input, args.in_format, parse_size(args.sensor_size)) as source:
        first = source.start_time_us() or 0
        start = None if args.start is None else first + to_microseconds(args.start)
        end = None if args.end is None else first + to_microseconds(args.end)
        count = convert(source, args.output, out_format, t_start_us=start, t_end_us=end,
                        progress=sys.stderr.isatty())
        size = f"{source.width} x {source.height}"
        in_format = source.format
    seconds = time.perf_counter() - began
    print(f"{args.output}: {count} events ({in_format} -> {out_format}, {size}) in {seconds:.2f} s "
          f"({count / max(seconds, 1e-9) / 1e6:.1f} M events/s)")
    return 0
