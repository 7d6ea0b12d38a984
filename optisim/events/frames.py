"""Event frames: the events of a time window as the network's (C, H, W) input.

The paper ("Training Data Generation") builds its event frame from the events of
an accumulation time dT = 50 ms, "taking average of total event occurrences per
pixel" with both polarities treated alike. Here that is the per-pixel event count
over the window, both polarities counted alike (``count``): Remark 2 of the paper
states that predictions stay consistent while speed x accumulation time is
constant, which holds for counts (a pixel's count is the distance the pattern moved
across it, times its log-intensity gradient, over the threshold) but not for counts
divided by the window length, which would scale with the speed. Two common
alternatives are offered as options:

``count``     (1, H, W) events per pixel, ON and OFF alike (the paper's).
``polarity``  (2, H, W) ON counts, then OFF counts.
``voxel``     (B, H, W) a voxel grid (Zhu et al., CVPR 2019): each event adds its
              sign (+1 ON, -1 OFF) to the two temporal bins around its normalised
              time ``(B - 1)(t - t_start) / window``, weighted linearly.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import atomic_path
from .stream import Events, to_microseconds

REPRESENTATIONS = ("count", "polarity", "voxel")


def channels(representation: str, bins: int = 5) -> int:
    """Number of channels C of a representation."""
    return {"count": 1, "polarity": 2, "voxel": bins}[representation]


def event_frame(events: Events, height: int, width: int, t_start: float, window: float,
                representation: str = "count", bins: int = 5) -> np.ndarray:
    """The event frame of the events with ``t_start <= t < t_start + window``.

    Args:
        events: a time-sorted stream (times in microseconds).
        height, width: sensor size in pixels.
        t_start, window: the window, seconds (the paper's dT is 0.05).
        representation: ``count``, ``polarity`` or ``voxel`` (module docstring).
        bins: temporal bins B of the voxel grid.

    Returns:
        (C, H, W) float32.

    Example:
        >>> ev = Events(np.array([0, 0, 1], np.uint16), np.array([0, 0, 0], np.uint16),
        ...             np.array([100, 200, 300], np.int64), np.array([1, 0, 1], np.uint8))
        >>> event_frame(ev, 1, 2, 0.0, 0.001)[0].tolist()
        [[2.0, 1.0]]
        >>> event_frame(ev, 1, 2, 0.0, 0.001, "polarity")[:, 0].tolist()
        [[1.0, 1.0], [1.0, 0.0]]
    """
    if representation not in REPRESENTATIONS:
        raise ValueError(f"representation must be one of {', '.join(REPRESENTATIONS)}, got {representation!r}")
    if bins < 1:
        raise ValueError(f"bins must be at least 1, got {bins}")
    t0 = to_microseconds(t_start)
    span = to_microseconds(window)
    if span <= 0:
        raise ValueError(f"window must be at least 1 us, got {window} s")
    ev = events.between(t0, t0 + span)
    n_pix = height * width
    if len(ev) and (int(ev.x.max()) >= width or int(ev.y.max()) >= height):
        raise ValueError(f"events outside the {width} x {height} sensor")
    pixel = ev.y.astype(np.int64) * width + ev.x
    if representation == "count":
        out = np.bincount(pixel, minlength=n_pix)[None]
    elif representation == "polarity":
        on = ev.p == 1
        out = np.stack([np.bincount(pixel[on], minlength=n_pix), np.bincount(pixel[~on], minlength=n_pix)])
    else:
        position = (ev.t - t0) * ((bins - 1) / span)
        lower = np.floor(position).astype(np.int64)
        upper_weight = position - lower
        sign = ev.p.astype(np.float64) * 2 - 1
        grid = np.bincount(lower * n_pix + pixel, weights=sign * (1 - upper_weight), minlength=bins * n_pix)
        up = lower + 1 < bins
        grid += np.bincount((lower[up] + 1) * n_pix + pixel[up], weights=(sign * upper_weight)[up],
                            minlength=bins * n_pix)
        out = grid.reshape(bins, n_pix)
    return out.reshape(-1, height, width).astype(np.float32)


def save_preview(frame: np.ndarray, path: str | Path, representation: str = "count") -> None:
    """A PNG of an event frame: counts in magma, polarity as red (ON) / blue (OFF),
    a voxel grid summed over time in a diverging map (red ON, blue OFF)."""
    from matplotlib.image import imsave  # matplotlib is slow to import: only when drawing

    def scale(x: np.ndarray) -> float:
        nonzero = np.abs(x[x != 0])
        return float(max(1.0, np.percentile(nonzero, 99.5))) if nonzero.size else 1.0

    with atomic_path(path) as tmp:
        if representation == "count":
            imsave(tmp, frame[0], cmap="magma", vmin=0, vmax=scale(frame[0]), format="png")
        elif representation == "polarity":
            rgb = np.zeros((*frame.shape[1:], 3), np.float32)
            rgb[..., 0] = frame[0] / scale(frame[0])
            rgb[..., 2] = frame[1] / scale(frame[1])
            imsave(tmp, np.clip(rgb, 0, 1), format="png")
        else:
            total = frame.sum(axis=0)
            v = scale(total)
            imsave(tmp, total, cmap="coolwarm", vmin=-v, vmax=v, format="png")
