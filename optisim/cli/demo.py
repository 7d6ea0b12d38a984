"""``optisim demo``: the whole pipeline on small defaults, ending in a report."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import _checks as checks

ORDER = 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the whole pipeline on small defaults and write a report",
                       description="PSF bank of the W aperture at Z_f = 0.5 m, an event-frame bank and a composed "
                                   "dataset, the quick network trained on it, evaluated on a rendered box-obstacle "
                                   "set, and a report with pictures. About 4 minutes on 2 CPU cores.")
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output directory (default demo-out)")
    p.add_argument("--workers", type=checks.integer(1, 1025), default=2, help="worker processes for the datasets (default 2)")
    p.add_argument("--tiny", action="store_true", help="the smallest settings (seconds, no accuracy; for CI)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..design.demo import run_demo
    from ..io import check_resumable_folder, mark_output_folder

    # the demo writes in place and reuses its own earlier folder; never one of the user's
    check_resumable_folder(args.out)
    mark_output_folder(args.out)

    report, headline = run_demo(args.out, workers=args.workers, tiny=args.tiny)
    print(f"report: {report}")
    print(f"demo: {headline}")
    return 0
