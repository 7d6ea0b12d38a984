"""Event frames: counts per pixel (the paper's), polarity channels, voxel grids, and the
consistency of Remark 2 (speed x accumulation time constant -> same event frame)."""

from __future__ import annotations

import numpy as np
import pytest

from optisim.events import EmulatorConfig, Events, emulate, event_frame


def make_events(x, y, t, p) -> Events:
    return Events(np.asarray(x, np.uint16), np.asarray(y, np.uint16), np.asarray(t, np.int64),
                  np.asarray(p, np.uint8))


def random_events(n: int, h: int, w: int, span_us: int, seed: int = 0) -> Events:
    rng = np.random.default_rng(seed)
    return make_events(rng.integers(0, w, n), rng.integers(0, h, n), np.sort(rng.integers(0, span_us, n)),
                       rng.integers(0, 2, n))


def test_count_frame_counts_every_event_of_the_window_both_polarities_alike():
    h, w = 7, 9
    ev = random_events(3000, h, w, 100_000)
    frame = event_frame(ev, h, w, t_start=0.02, window=0.05)
    assert frame.shape == (1, h, w) and frame.dtype == np.float32
    expected = np.zeros((h, w))
    for x, y, t in zip(ev.x, ev.y, ev.t):  # the definition, one event at a time
        if 20_000 <= t < 70_000:
            expected[y, x] += 1
    assert np.array_equal(frame[0], expected)


def test_window_is_half_open():
    ev = make_events([0, 0, 0], [0, 0, 0], [999, 1000, 1999], [1, 1, 1])
    assert event_frame(ev, 1, 1, 0.001, 0.001)[0, 0, 0] == 2  # 1000 and 1999, not 999
    ev = make_events([0], [0], [2000], [0])
    assert event_frame(ev, 1, 1, 0.001, 0.001)[0, 0, 0] == 0


def test_polarity_frame_splits_the_count_into_on_and_off():
    h, w = 5, 6
    ev = random_events(2000, h, w, 50_000, seed=1)
    pol = event_frame(ev, h, w, 0.0, 0.05, representation="polarity")
    assert pol.shape == (2, h, w)
    assert np.array_equal(pol.sum(axis=0), event_frame(ev, h, w, 0.0, 0.05)[0])
    on = ev.p == 1
    assert pol[0].sum() == on.sum() and pol[1].sum() == (~on).sum()


def test_voxel_grid_is_bilinear_in_time_and_signed_by_polarity():
    bins, window_us = 5, 40_000  # bin centres every 10 ms
    ev = make_events([0, 1, 1, 2], [0, 0, 0, 0], [10_000, 15_000, 25_000, 39_000], [1, 0, 1, 1])
    grid = event_frame(ev, 1, 3, 0.0, window_us / 1e6, representation="voxel", bins=bins)
    assert grid.shape == (bins, 1, 3)
    assert grid[:, 0, 0].tolist() == [0, 1, 0, 0, 0]  # on a bin centre: all there
    # 15 ms OFF: -0.5 to bins 1 and 2; 25 ms ON: +0.5 to bins 2 and 3 -> bin 2 cancels
    assert np.allclose(grid[:, 0, 1], [0, -0.5, 0.0, 0.5, 0])
    assert np.allclose(grid[:, 0, 2], [0, 0, 0, 0.1, 0.9])  # 39 ms: 90 % to the last bin
    ev = random_events(4000, 4, 4, 40_000, seed=2)
    grid = event_frame(ev, 4, 4, 0.0, 0.04, representation="voxel", bins=bins)
    signed = np.zeros((4, 4))
    np.add.at(signed, (ev.y, ev.x), np.where(ev.p == 1, 1.0, -1.0))
    assert np.allclose(grid.sum(axis=0), signed, atol=1e-4)  # weights of each event sum to its sign


def test_bad_requests_are_refused():
    ev = random_events(10, 3, 3, 1000)
    with pytest.raises(ValueError, match="representation"):
        event_frame(ev, 3, 3, 0.0, 0.05, representation="histogram")
    with pytest.raises(ValueError, match="outside"):
        event_frame(ev, 2, 2, 0.0, 0.05)
    with pytest.raises(ValueError, match="window"):
        event_frame(ev, 3, 3, 0.0, 0.0)


def sliding_disc_frames(speed_px_per_s: float, step_px: float, distance_px: float, h: int = 24, w: int = 40):
    """A disc sliding ``distance_px``, sampled every ``step_px`` of travel."""
    yy, xx = np.mgrid[0:h, 0:w]
    n = int(round(distance_px / step_px))
    out = []
    for i in range(n + 1):
        cx = 8 + i * step_px
        d = np.hypot(xx - cx, yy - h / 2)
        out.append((i * step_px / speed_px_per_s, np.clip(6.5 - d, 0, 1).astype(np.float32)))
    return out


def test_event_frames_agree_when_speed_times_accumulation_time_is_constant():
    # Remark 2: twice the speed over half the accumulation time gives the same frame.
    cfg = EmulatorConfig.preset("clean")
    distance = 10.0  # pixels travelled within the window
    frames = []
    for speed in (200.0, 400.0):  # px/s
        window = distance / speed
        events = emulate(sliding_disc_frames(speed, 0.25, distance), cfg)
        frames.append(event_frame(events, 24, 40, 0.0, window + 1e-6))
    slow, fast = frames
    assert slow.sum() > 500
    assert np.abs(slow - fast).sum() <= 0.01 * slow.sum()
    # a frame normalised by its window length would not agree: the counts do
    assert not np.allclose(slow / (distance / 200.0), fast / (distance / 400.0))
