"""``optisim plot``: the paper's figures from the optics model."""

from __future__ import annotations

import argparse
from pathlib import Path

ORDER = 15


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="reproduce the paper's figures from the optics model")
    figures = p.add_subparsers(dest="figure", metavar="FIGURE", required=True, parser_class=type(p))
    q = figures.add_parser("blur-sensitivity", help="Fig. 3: ds/dZ against Z for several N and f",
                           description="Write blur_sensitivity.png and blur_sensitivity.csv (Eq. 7: ds/dZ against "
                                       "Z from 0.5 to 3 m, varying N at f = 35 mm and f at N = 16).")
    q.add_argument("--out", required=True, type=Path, help="output directory")
    q.add_argument("--focus", type=float, default=0.5, help="focus distance Z_f, metres (default 0.5)")
    q.set_defaults(func=run_blur_sensitivity)


def run_blur_sensitivity(args: argparse.Namespace) -> int:
    from ..plots import plot_blur_sensitivity

    png, table = plot_blur_sensitivity(args.out, focus_distance=args.focus)
    print(f"wrote {png} and {table}")
    return 0
