"""The ``optisim`` command: argument parsing and calls into the stages, nothing else.

Each module of this package defines ``register(subparsers)`` for its verbs and an
``ORDER`` that places it in ``optisim --help``; modules are found automatically, so a
new verb is a new file. Heavy libraries (Mitsuba, torch) are imported inside the
handlers, which keeps ``--help`` instant.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from .. import __version__
from ..errors import OptisimError


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, not a usage dump."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="optisim",
        description="Optics simulator and dataset factory for coded-aperture event cameras "
        "lit by an infrared dot projector.",
    )
    parser.add_argument("--version", action="version", version=f"optisim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=Parser)
    modules = [
        importlib.import_module(f"{__name__}.{m.name}")
        for m in pkgutil.iter_modules(__path__)
        if not m.name.startswith("_")
    ]
    for module in sorted(modules, key=lambda m: getattr(m, "ORDER", 100)):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except OptisimError as err:
        print(f"optisim: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("optisim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
