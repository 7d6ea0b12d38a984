"""Events: the pixel model, the DSEC file layout and the paper's event frames.

Any sequence of linear-intensity frames becomes an event stream as an event sensor
would produce it (:class:`EventEmulator`), stored as DSEC does (:func:`write_events`,
:func:`read_events`) and turned into the network's input (:func:`event_frame`).
"""

from .config import PRESETS, EmulatorConfig
from .pixel import EventEmulator, emulate, log_intensity
from .stream import Events

__all__ = ["PRESETS", "EmulatorConfig", "EventEmulator", "Events", "emulate", "log_intensity"]
