"""Events: the pixel model, the DSEC file layout and the paper's event frames.

Any sequence of linear-intensity frames becomes an event stream as an event sensor
would produce it (:class:`EventEmulator`), stored as DSEC does (:func:`write_events`,
:class:`EventWriter`, :func:`read_events`, :class:`EventFile`) and turned into the
network's input (:func:`event_frame`).
"""

from .config import PRESETS, EmulatorConfig
from .dsec import EventFile, EventWriter, read_events, write_events
from .frames import REPRESENTATIONS, event_frame
from .pixel import EventEmulator, emulate, log_intensity
from .stream import Events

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
