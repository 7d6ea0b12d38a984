"""The CLI's one validation layer: typed numeric options and the cost limits of each verb.

Numeric options go through the ``argparse`` types below, so ``inf``, ``nan``, a negative
seed or an absurd size is a one-line usage error (exit 2) before anything runs. Work a
request implies (items, bytes) is estimated from the request and compared with
:data:`LIMITS` before any is done; ``--allow-large`` lifts the default limits (README,
"Limits"), never the hard ones that protect the machine or a file format.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from collections.abc import Callable

from ..errors import OptisimError

#: Mitsuba takes its sampler seed as an unsigned 32-bit integer; every seed shares that range.
SEED_LIMIT = 2**32

ALLOW_LARGE = "--allow-large"


@dataclasses.dataclass(frozen=True)
class Limit:
    """A default bound on the work of one request, lifted by ``--allow-large``."""

    what: str
    """What is counted, in the plural (``"PSFs per psf-bank run"``)."""
    default: float
    """Largest count accepted without ``--allow-large``."""
    unit: str = ""
    """Unit of the count for messages (``"bytes"``, ``"s"``), empty for plain items."""


LIMITS: dict[str, Limit] = {
    "psfs": Limit("PSFs per psf-bank run (apertures x focus distances x depths)", 1000),
    "psf_size": Limit("pixels per side of a PSF patch", 1025),
    "frames": Limit("frames per render-sequence window", 2000),
    "light_paths": Limit("light paths per render or render-sequence run (pixels x spp x frames)", 10**10),
    "psf_paths": Limit("light paths per psf-bank run (PSFs x patch pixels x spp)", 10**11),
    "event_frames_bytes": Limit("of event frames per event-frames run", 4 * 2**30, "bytes"),
    "event_frames": Limit("event frames per event-frames run", 100_000),
    "events_pixel_frames": Limit("frames x pixels emulated per events run", 2 * 10**9),
    "recording_s": Limit("of recording per events run", 600, "s"),
    "samples": Limit("samples per dataset build", 20_000),
    "dataset_bytes": Limit("of event frames and depth maps per dataset build", 16 * 2**30, "bytes"),
    "sensor_px": Limit("pixels per side of a sensor size guessed from the events", 4096),
    "bench_training": Limit("training sample passes per aperture benchmark (configurations x seeds x "
                            "training samples x epochs)", 250_000),
}


def check_limit(key: str, needed: float, allow_large: bool, detail: str = "") -> None:
    """Refuse ``needed`` beyond ``LIMITS[key]`` (unless ``allow_large``), naming the flag."""
    limit = LIMITS[key]
    if allow_large or needed <= limit.default:
        return
    raise OptisimError(f"{detail or 'the request'}: {_amount(needed, limit.unit)} {limit.what}, above the limit of "
                       f"{_amount(limit.default, limit.unit)}; pass {ALLOW_LARGE} to lift it")


def check_memory(nbytes: float, what: str) -> None:
    """Refuse, whatever the flags, an allocation larger than this machine's memory."""
    total = _physical_memory()
    if total and nbytes > total:
        raise OptisimError(f"{what} would take {_amount(nbytes, 'bytes')}, more than this machine's "
                           f"{_amount(total, 'bytes')} of memory")


def _physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 0


def _amount(value: float, unit: str = "") -> str:
    if unit == "bytes":
        return f"{value / 2**30:.3g} GiB" if value >= 2**30 else f"{value / 2**20:.3g} MiB"
    text = f"{int(value)}" if float(value).is_integer() and abs(value) < 1e12 else f"{value:.4g}"
    return f"{text} {unit}" if unit else text


def add_allow_large(p: argparse.ArgumentParser) -> None:
    p.add_argument(ALLOW_LARGE, action="store_true",
                   help="lift the default limits on the work of one request (README, Limits)")


def add_overwrite(p: argparse.ArgumentParser, what: str = "an output folder optisim wrote") -> None:
    p.add_argument("--overwrite", action="store_true", help=f"replace {what} (never anything else)")


# ---------------------------------------------------------------------------------
# argparse types: each raises ArgumentTypeError, which the parser prints as one line


def number(low: float | None = None, high: float | None = None, *, low_open: bool = False,
           what: str = "a number") -> Callable[[str], float]:
    """A finite float in [low, high] (``low_open``: (low, high])."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {what}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
        if low is not None and (value < low or (low_open and value == low)):
            bound = f"> {low:g}" if low_open else f">= {low:g}"
            raise argparse.ArgumentTypeError(f"{text}: must be {bound}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"{text}: must be <= {high:g}")
        return value

    return parse


def usable_cores() -> int:
    """The cores this process may run on (its affinity, which a container narrows)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def threads(text: str) -> int:
    """A thread count from 1 to the usable cores: more threads than cores only wait on each
    other (a design's step ran 20x slower)."""
    value = integer(1)(text)
    if value > usable_cores():
        raise argparse.ArgumentTypeError(f"{value}: more than this machine's {usable_cores()} cores")
    return value


def integer(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An integer in [low, high)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer") from None
        if low is not None and value < low:
            raise argparse.ArgumentTypeError(f"{text}: must be at least {low}")
        if high is not None and value >= high:
            raise argparse.ArgumentTypeError(f"{text}: must be less than {high}")
        return value

    return parse


seed = integer(0, SEED_LIMIT)
positive = number(0.0, low_open=True, what="a positive number")
non_negative = number(0.0, what="a number >= 0")
