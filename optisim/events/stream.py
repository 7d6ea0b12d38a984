"""An event stream: the (x, y, t, p) arrays every event-vision dataset stores."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

MICROSECONDS = 1_000_000
"""Event time stamps are integer microseconds, as an event sensor's clock counts."""


def to_microseconds(seconds: float) -> int:
    """A time in whole microseconds (rounded down; exact for times on the microsecond grid).

    Window bounds and frame times go through this; an event's own stamp is the tick
    ``ceil(t) - 1`` (see :meth:`EventEmulator.feed`), so the events of the frame step
    (t0, t1] are those with ``to_microseconds(t0) <= t < to_microseconds(t1)``.
    """
    return int(np.floor(seconds * MICROSECONDS + 1e-6))


@dataclasses.dataclass(frozen=True)
class Events:
    """Events sorted by time: pixel column ``x``, row ``y``, time ``t``, polarity ``p``.

    ``x`` and ``y`` are uint16, ``t`` int64 microseconds on the emulator's clock (the
    frames' timestamps; an event at time t has the stamp ``ceil(t) - 1``), ``p`` uint8
    with 1 for ON (brighter) and 0 for OFF, as in DSEC.
    """

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    p: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t)
        for name, dtype in (("x", np.uint16), ("y", np.uint16), ("t", np.int64), ("p", np.uint8)):
            arr = getattr(self, name)
            if arr.dtype != dtype or arr.ndim != 1 or len(arr) != n:
                raise ValueError(f"Events.{name} must be a 1-D {np.dtype(dtype).name} array of length {n}, "
                                 f"got {arr.dtype} {arr.shape}")

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls) -> Events:
        return cls(np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int64), np.empty(0, np.uint8))

    @staticmethod
    def concatenate(parts: Sequence[Events]) -> Events:
        """Join consecutive streams (each sorted and later than the one before)."""
        if not parts:
            return Events.empty()
        if len(parts) == 1:
            return parts[0]
        return Events(*(np.concatenate([getattr(e, f) for e in parts]) for f in ("x", "y", "t", "p")))

    def between(self, t_start_us: int, t_end_us: int) -> Events:
        """The events with ``t_start_us <= t < t_end_us`` (a view, no copy).

        Example:
            >>> ev = Events(np.zeros(4, np.uint16), np.zeros(4, np.uint16),
            ...             np.array([10, 20, 20, 30], np.int64), np.ones(4, np.uint8))
            >>> ev.between(20, 30).t.tolist(), len(Events.concatenate([ev, ev.between(30, 31)]))
            ([20, 20], 5)
        """
        lo, hi = np.searchsorted(self.t, [t_start_us, t_end_us], side="left")
        return Events(self.x[lo:hi], self.y[lo:hi], self.t[lo:hi], self.p[lo:hi])
