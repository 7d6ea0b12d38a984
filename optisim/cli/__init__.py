"""The ``optisim`` command: argument parsing and calls into the stages, nothing else.

Each module of this package defines ``register(subparsers)`` for its verbs and an
``ORDER`` that places it in ``optisim --help``; modules are found automatically, so a
new verb is a new file. Heavy libraries (Mitsuba, torch) are imported inside the
handlers, which keeps ``--help`` instant.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import pkgutil
import signal
import sys

from .. import __version__
from ..errors import OptisimError

#: Failures of the machine, not of optisim: a full disk, a read-only or vanished
#: mount. One line names the file; a traceback would say nothing more to the user.
MACHINE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO, errno.ESTALE}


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


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised like Ctrl-C so the same cleanup (temporary folders) runs."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


@contextlib.contextmanager
def signals_raise():
    """While inside, SIGTERM and SIGHUP raise :class:`Terminated` (SIGINT already raises
    KeyboardInterrupt), so every ``finally`` runs; the previous handlers come back after.
    A signal the caller ignores (``nohup`` ignores SIGHUP) stays ignored."""
    previous = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError, OSError):  # not the main thread, or no such signal here
            if signal.getsignal(sig) is signal.SIG_IGN:
                continue  # ignored by whoever started us (nohup): a closed terminal must not stop the run
            previous[sig] = signal.signal(sig, _raise_terminated)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        with signals_raise():
            return int(args.func(args) or 0)
    except OptisimError as err:
        print(f"optisim: error: {err}", file=sys.stderr)
        return 2
    except Terminated as err:
        print(f"optisim: stopped by {err}; partial output removed", file=sys.stderr)
        return 128 + err.signum
    except KeyboardInterrupt:
        print("optisim: interrupted; partial output removed", file=sys.stderr)
        return 130
    except MemoryError:
        print("optisim: error: out of memory; ask for less (see the Limits table in README.md)", file=sys.stderr)
        return 2
    except OSError as err:
        if err.errno not in MACHINE_ERRORS:
            raise
        where = f"{err.filename}: " if err.filename else ""
        print(f"optisim: error: {where}{err.strerror}; partial output removed", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
