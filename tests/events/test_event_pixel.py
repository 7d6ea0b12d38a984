"""The event pixel held to physics: log response, ESIM invariant, analytic crossings,
refractory period, photoreceptor bandwidth, and the statistics of mismatch and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from optisim.errors import OptisimError
from optisim.events import EmulatorConfig, EventEmulator, Events, emulate, log_intensity

CLEAN = EmulatorConfig.preset("clean")


def per_pixel(events: Events, width: int) -> dict[int, np.ndarray]:
    """Indices of each pixel's events, in time order."""
    pixel = events.y.astype(np.int64) * width + events.x
    order = np.argsort(pixel, kind="stable")
    keys, starts = np.unique(pixel[order], return_index=True)
    return dict(zip(keys.tolist(), np.split(order, starts[1:])))


def ramp_frames(slopes: np.ndarray, times: np.ndarray, level0: float = 0.0):
    """Frames whose log intensity rises linearly, ``level0 + slope * t`` (above I_lin)."""
    return [(t, np.exp(level0 + slopes * t).astype(np.float32)) for t in times]


# ---------------------------------------------------------------------------------
# The log response


def test_log_intensity_is_log_above_the_linear_segment_and_its_tangent_below():
    cfg = EmulatorConfig.preset("clean", linear_intensity=0.02)
    a = cfg.linear_intensity
    above = np.array([a, 0.1, 1.0, 37.0])
    assert np.allclose(log_intensity(above, cfg), np.log(above), rtol=0, atol=1e-12)
    below = np.array([0.0, 0.25 * a, 0.5 * a])
    assert np.allclose(log_intensity(below, cfg), math.log(a) + below / a - 1, rtol=0, atol=1e-12)
    # Continuous with a continuous slope (1/a) at the junction, and finite at 0.
    eps = 1e-7
    left, mid, right = log_intensity(np.array([a - eps, a, a + eps]), cfg)
    assert abs((mid - left) / eps - 1 / a) < 1e-3 / a and abs((right - mid) / eps - 1 / a) < 1e-3 / a
    assert np.isfinite(log_intensity(np.zeros(3), cfg)).all()
    # numpy and torch give the same values
    x = np.array([0.0, 0.003, 0.02, 0.5, 4.0], np.float32)
    assert np.allclose(log_intensity(torch.from_numpy(x), cfg).numpy(), log_intensity(x, cfg), atol=1e-6)


# ---------------------------------------------------------------------------------
# The clean pixel: ESIM's invariant and analytic crossings


def moving_blobs(height: int, width: int, n: int, seed: int = 0) -> np.ndarray:
    """Bright blobs on an exactly black background, moving and flickering."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    frames = np.zeros((n, height, width), np.float32)
    centres = rng.uniform(0, [height, width], (6, 2))
    velocity = rng.uniform(-0.8, 0.8, (6, 2))
    for i in range(n):
        for (cy, cx), (vy, vx) in zip(centres, velocity):
            d2 = (yy - cy - vy * i) ** 2 + (xx - cx - vx * i) ** 2
            frames[i] += (1.5 + np.sin(0.3 * i)) * np.clip(1.2 - d2 / 16.0, 0, None)
    return frames


def test_clean_events_reconstruct_log_intensity_within_one_threshold_at_every_frame():
    h, w = 24, 32
    frames = moving_blobs(h, w, 40)
    times = np.cumsum(np.random.default_rng(1).uniform(2e-4, 2e-3, len(frames)))
    emu = EventEmulator(CLEAN, h, w, seed=0)
    emu.reset(frames[0], times[0])
    start = log_intensity(frames[0].astype(np.float64), CLEAN).ravel()
    integral = np.zeros(h * w)
    theta = CLEAN.threshold_on
    n_events = 0
    for frame, t in zip(frames[1:], times[1:]):
        ev = emu.feed(frame, t)
        n_events += len(ev)
        np.add.at(integral, ev.y.astype(np.int64) * w + ev.x, np.where(ev.p == 1, theta, -theta))
        residual = log_intensity(frame.astype(np.float64), CLEAN).ravel() - start - integral
        assert np.abs(residual).max() < theta * (1 + 1e-5)  # float32 state
    assert n_events > 1000  # the scene did move


def test_ramp_events_match_the_analytic_crossings():
    # Per pixel a different slope (ON rising, OFF falling), frames at irregular
    # times far apart: many events per pixel per frame step, each at its own time.
    # Log intensity stays within [log I_lin, 12]: the log part of the response.
    # One step is longer than 65.5 ms, beyond 16-bit microsecond offsets.
    duration = 0.1
    slopes = np.array([[20.0, 48.5, 78.5], [-27.5, -55.0, -75.0]])
    times = np.array([0.0, 0.0131, 0.0883, 0.0957, duration])
    events = emulate(ramp_frames(slopes, times, level0=4.0), CLEAN)
    theta = CLEAN.threshold_on
    groups = per_pixel(events, slopes.shape[1])
    for pixel, slope in enumerate(slopes.ravel()):
        n = int(np.floor(abs(slope) * duration / theta + 1e-9))
        true_us = np.arange(1, n + 1) * theta / abs(slope) * 1e6
        got = groups[pixel]
        assert len(got) == n, (pixel, len(got), n)
        assert (events.p[got] == (1 if slope > 0 else 0)).all()
        late = true_us - events.t[got]  # stamped with the tick (t - 1, t] us holding the crossing
        assert late.min() >= -1e-3 and late.max() < 1 + 1e-3, (pixel, late.min(), late.max())
    assert (np.diff(events.t) >= 0).all()
    # Several events per pixel in one frame step, each at its own (checked) time.
    steps = np.searchsorted(times * 1e6, events.t, side="left")
    pixel = events.y.astype(np.int64) * 3 + events.x
    per_step = np.bincount(steps * 6 + pixel)
    assert per_step.max() >= 20


def test_feed_returns_the_events_of_the_half_open_step():
    slopes = np.full((1, 1), 100.0)
    emu = EventEmulator(CLEAN, 1, 1)
    emu.reset(np.ones((1, 1), np.float32), 0.0)
    steps = [0.0021, 0.0041, 0.0105]  # crossings every 2 ms: 2 | 4 | 6, 8, 10 ms
    counts, previous = [], 0.0
    for t in steps:
        ev = emu.feed(np.exp(slopes * t).astype(np.float32), t)
        assert ((ev.t >= round(previous * 1e6)) & (ev.t < round(t * 1e6))).all()  # ticks [t_prev, t)
        counts.append(len(ev))
        previous = t
    assert counts == [1, 1, 3]


# ---------------------------------------------------------------------------------
# Non-idealities


def test_refractory_period_spaces_events_by_the_period_plus_a_thresholds_worth():
    tau = 3e-4
    cfg = EmulatorConfig.preset("clean", refractory_period=tau)
    slopes = np.array([[1000.0, 3000.0, -1000.0]])  # theta / slope = 0.2, 0.067, 0.2 ms
    times = np.linspace(0, 0.006, 4)  # 2 ms steps: resets straddle frame steps
    events = emulate(ramp_frames(slopes, times, level0=2.0), cfg)
    for pixel, group in per_pixel(events, 3).items():
        gaps = np.diff(events.t[group])
        expected = (tau + 0.2 / abs(slopes.ravel()[pixel])) * 1e6
        assert len(gaps) > 10
        assert gaps.min() >= tau * 1e6 - 1  # never inside the refractory period
        assert np.abs(gaps - expected).max() <= 1.5


def test_photoreceptor_bandwidth_rises_with_intensity():
    # A step up at t = 0, sampled finely: the output approaches the new log intensity
    # as 1 - exp(-t / tau), tau = 1 / (2 pi f), f = cutoff (I + I_lin) / (I + I_lin + I_c).
    cfg = EmulatorConfig.preset("clean", cutoff_hz=2000.0, cutoff_intensity=1.0)
    before = np.array([[0.02, 0.4]], np.float32)
    after = before * np.float32(np.exp(2.0))  # +2 in log: 9 ON events each
    dt = 2e-6
    frames = [(0.0, before)] + [(i * dt, after) for i in range(1, 2001)]
    events = emulate(frames, cfg)
    groups = per_pixel(events, 2)
    for pixel, intensity in enumerate(after.ravel()):
        lit = intensity + cfg.linear_intensity
        tau = 1 / (2 * math.pi * cfg.cutoff_hz * lit / (lit + cfg.cutoff_intensity))
        k = np.arange(1, 10)
        expected_us = -tau * np.log(1 - k * 0.2 / 2.0) * 1e6
        got = events.t[groups[pixel]]
        assert len(got) == 9
        # the discrete filter lags its continuous model by under one step (2 us)
        assert np.abs(got - expected_us).max() < 4, (pixel, got, expected_us)
    # the darker pixel (intensity 0.15) is slower than the brighter (2.96)
    assert events.t[groups[0]][-1] > 3 * events.t[groups[1]][-1]


def test_threshold_mismatch_has_the_configured_spread():
    sigma = 0.03
    cfg = EmulatorConfig.preset("clean", threshold_sigma=sigma)
    h, w = 60, 60
    slope = 80.0  # theta / slope = 2.5 ms between events, 40 events per pixel
    times = np.linspace(0, 0.1, 11)
    for sign, polarity in ((1, 1), (-1, 0)):
        frames = ramp_frames(np.full((h, w), sign * slope), times, level0=5.0)
        events = emulate(frames, cfg, seed=4)
        assert (events.p == polarity).all()
        # Event spacing along a ramp is each pixel's threshold over the slope.
        measured = np.array([np.diff(events.t[g]).mean() * 1e-6 * slope for g in per_pixel(events, w).values()])
        assert len(measured) == h * w
        assert abs(measured.mean() - 0.2) < 0.005
        assert abs(measured.std() - sigma) < 0.1 * sigma, measured.std()


def test_shot_noise_rate_follows_intensity():
    rate, corner = 20.0, 0.5
    cfg = EmulatorConfig.preset("clean", shot_noise_rate_hz=rate, shot_noise_intensity=corner)
    h, w = 40, 64
    scene = np.zeros((h, w), np.float32)
    scene[:, w // 2:] = corner  # rate halves here
    duration = 2.0
    events = emulate([(i * 0.01, scene) for i in range(int(duration / 0.01) + 1)], cfg, seed=5)
    dark = events.x < w // 2
    n_half = h * w // 2
    assert dark.sum() / (n_half * duration) == pytest.approx(rate, rel=0.1)
    assert (~dark).sum() / (n_half * duration) == pytest.approx(rate / 2, rel=0.1)
    assert events.p.mean() == pytest.approx(0.5, abs=0.03)
    # a Poisson process: counts per pixel have variance close to their mean
    counts = np.bincount(events.y[dark].astype(np.int64) * w + events.x[dark], minlength=h * w)
    counts = counts.reshape(h, w)[:, : w // 2]
    assert counts.var() / counts.mean() == pytest.approx(1.0, abs=0.2)


def test_leak_events_fire_on_at_the_configured_rate():
    rate = 5.0
    cfg = EmulatorConfig.preset("clean", leak_rate_hz=rate, leak_jitter=0.1)
    h, w = 32, 32
    scene = np.full((h, w), 0.3, np.float32)
    duration = 2.0
    events = emulate([(i * 0.01, scene) for i in range(int(duration / 0.01) + 1)], cfg, seed=6)
    assert len(events) / (h * w * duration) == pytest.approx(rate, rel=0.1)
    assert (events.p == 1).all()
    # each pixel's leak events are periodic: the gaps spread only by the jitter
    gaps = np.concatenate([np.diff(events.t[g]) for g in per_pixel(events, w).values()]) * 1e-6
    assert np.std(1 / gaps) / rate == pytest.approx(0.1, abs=0.03)


# ---------------------------------------------------------------------------------
# Seeds, streaming, devices, inputs


def test_same_seed_same_events_other_seed_other_events():
    frames = moving_blobs(16, 20, 15)
    seq = [(i * 1e-3, f) for i, f in enumerate(frames)]
    cfg = EmulatorConfig.preset("default", shot_noise_rate_hz=50.0)
    a, b, c = emulate(seq, cfg, seed=7), emulate(seq, cfg, seed=7), emulate(seq, cfg, seed=8)
    for field in ("x", "y", "t", "p"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert len(a) != len(c) or not all(np.array_equal(getattr(a, f), getattr(c, f)) for f in "xytp")


def test_reset_replays_and_state_does_not_grow():
    frames = moving_blobs(16, 20, 30)
    emu = EventEmulator(EmulatorConfig.preset("noisy"), 16, 20, seed=1)

    def run(seed=None) -> Events:
        emu.reset(frames[0], 0.0, seed=seed)
        return Events.concatenate([emu.feed(f, i * 1e-3) for i, f in enumerate(frames[1:], 1)])

    def state_size() -> int:
        return sum(v.numel() for v in vars(emu).values() if isinstance(v, torch.Tensor))

    emu.reset(frames[0], 0.0)
    size = state_size()
    thresholds = emu.threshold_on.clone()
    first, second = run(), run()
    assert np.array_equal(first.t, second.t) and np.array_equal(first.x, second.x)
    assert state_size() == size
    # another sequence seed: other noise on the same sensor
    third = run(seed=99)
    assert torch.equal(emu.threshold_on, thresholds)
    assert len(third) != len(first) or not np.array_equal(third.t, first.t)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device: CPU/CUDA agreement not checked")
def test_cuda_gives_the_cpu_events():
    frames = moving_blobs(32, 40, 20)
    seq = [(i * 1e-3, f) for i, f in enumerate(frames)]
    cpu = emulate(seq, CLEAN, device="cpu")
    gpu = emulate(seq, CLEAN, device="cuda")
    assert abs(len(cpu) - len(gpu)) <= 1e-4 * len(cpu) + 2


@pytest.mark.parametrize(
    "frame, t, fragment",
    [
        (np.full((4, 5), np.nan, np.float32), 0.01, "NaN"),
        (np.full((4, 5), -1.0, np.float32), 0.01, "non-negative"),
        (np.full((4, 5), np.inf, np.float32), 0.01, "finite"),
        (np.ones((5, 4), np.float32), 0.01, "shape"),
        (np.ones((4, 5), np.float32), 0.0, "increase"),
    ],
)
def test_bad_frames_are_refused_with_a_clear_error(frame, t, fragment):
    emu = EventEmulator(CLEAN, 4, 5)
    emu.reset(np.ones((4, 5), np.float32), 0.0)
    with pytest.raises(OptisimError, match=fragment):
        emu.feed(frame, t)


# ---------------------------------------------------------------------------------
# The vectorised step against a one-pixel-at-a-time, one-event-at-a-time model


def step_one_pixel(a, b, ref, th_on, th_off, free, tau, noise):
    """The pixel model event by event: E(s) = a + (b - a) s; noise = [(s, is_on)]."""
    k = b - a
    events = []
    if free > 1:
        return events, ref, free
    if free > 0:
        ref = a + k * free
    now = max(free, 0.0)
    pending = sorted(noise)
    while True:
        pending = [n for n in pending if n[0] >= now]  # noise inside a reset is lost
        if k > 0:
            s_cross, polarity, level = (ref + th_on - a) / k, 1, ref + th_on
        elif k < 0:
            s_cross, polarity, level = (ref - th_off - a) / k, 0, ref - th_off
        else:
            s_cross, polarity, level = math.inf, 0, ref
        s_noise = pending[0][0] if pending else math.inf
        if min(s_cross, s_noise) > 1:
            return events, ref, (free if tau > 0 else None)
        if s_cross <= s_noise:
            t, p, after = s_cross, polarity, level
        else:
            (t, on), p = pending.pop(0), None
            p, after = int(on), a + k * t
        events.append((t, p))
        if tau == 0:
            ref, now = after, t
            continue
        free = now = t + tau
        if free > 1:
            return events, ref, free
        ref = a + k * free


@pytest.mark.parametrize("tau", [0.0, 0.07])
def test_step_matches_the_event_by_event_model(tau):
    from optisim.events.step import fire

    rng = np.random.default_rng(11)
    m = 400
    th_on = rng.uniform(0.1, 0.3, m).astype(np.float32)
    th_off = rng.uniform(0.1, 0.3, m).astype(np.float32)
    a = rng.uniform(-3, 3, m).astype(np.float32)
    b = (a + rng.uniform(-2.5, 2.5, m)).astype(np.float32)
    b[:20] = a[:20]  # still pixels
    ref = (a - rng.uniform(-0.99, 0.99, m) * np.where(rng.random(m) < 0.5, th_on, th_off)).astype(np.float32)
    ref = np.clip(ref, a - 0.99 * th_on, a + 0.99 * th_off)  # within the band: a - ref in (-th_off, th_on)
    free = np.where(rng.random(m) < 0.3, rng.uniform(0, 1.3, m), 0.0) if tau else None
    n_noise = 300
    noise_pixel = np.sort(rng.integers(0, m, n_noise))
    noise_s = rng.uniform(0, 1, n_noise).astype(np.float32)
    order = np.lexsort((noise_s, noise_pixel))
    noise_pixel, noise_s = noise_pixel[order], noise_s[order]
    noise_on = rng.random(n_noise) < 0.5

    t = torch.from_numpy
    j, s, p, new_ref, new_free = fire(t(a), t(b), t(ref.copy()), t(th_on), t(th_off),
                                      None if free is None else t(free.copy()), tau,
                                      (t(noise_pixel), t(noise_s), t(noise_on)))
    j, s, p = j.numpy(), s.numpy(), p.numpy()
    total = 0
    for i in range(m):
        noise = [(float(x), bool(o)) for x, o, q in zip(noise_s, noise_on, noise_pixel) if q == i]
        want, want_ref, want_free = step_one_pixel(float(a[i]), float(b[i]), float(ref[i]), float(th_on[i]),
                                                   float(th_off[i]), 0.0 if free is None else float(free[i]),
                                                   tau, noise)
        mine = j == i
        got = sorted(zip(s[mine].tolist(), p[mine].tolist()))
        assert len(got) == len(want), (i, got, want)
        for (gs, gp), (ws, wp) in zip(got, want):
            assert gp == wp and abs(gs - ws) < 2e-5, (i, got, want)
        if tau == 0 or want_free <= 1:
            assert abs(float(new_ref[i]) - want_ref) < 1e-4, (i, float(new_ref[i]), want_ref)
        if tau:
            assert abs(float(new_free[i]) - want_free) < 1e-5
        total += len(want)
    assert total > 1000
