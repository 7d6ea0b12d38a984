"""Events: the pixel model, the DSEC file layout and the paper's event frames.

Any sequence of linear-intensity frames becomes an event stream as an event sensor
would produce it (:class:`EventEmulator`), stored as DSEC does (:func:`write_events`,
:class:`EventWriter`, :func:`read_events`, :class:`EventFile`) and turned into the
network's input (:func:`event_frame`).

The pixel model runs in torch; its names (:class:`EventEmulator`, :func:`emulate`,
:func:`log_intensity`) are imported on first use, so that reading, writing and
converting event files (``optisim convert``) never pays torch's start-up.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .config import PRESETS, EmulatorConfig
from .dsec import EventFile, EventWriter, read_events, write_events
from .frames import REPRESENTATIONS, event_frame
from .stream import Events

if TYPE_CHECKING:
    from .pixel import EventEmulator, emulate, log_intensity

#: Names served from a submodule that imports torch, loaded on first access.
_LAZY = {"EventEmulator": "pixel", "emulate": "pixel", "log_intensity": "pixel"}

__all__ = [
    "PRESETS",
    "REPRESENTATIONS",
    "EmulatorConfig",
    "EventEmulator",
    "EventFile",
    "EventWriter",
    "Events",
    "emulate",
    "event_frame",
    "log_intensity",
    "read_events",
    "write_events",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
