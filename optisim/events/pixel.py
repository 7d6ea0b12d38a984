"""The event pixel: from linear-intensity frames to events, streaming, in torch.

Each pixel compares its photoreceptor output ``E`` (log intensity, optionally
low-passed) with the value it memorised at its last event; when the difference
reaches the pixel's ON threshold (or falls to minus its OFF threshold) it fires and
memorises the new value. Between two frames ``E`` is interpolated linearly in time,
so a pixel fires every threshold crossing of the step, each at its own time
(ESIM, Rebecq et al. 2018): no global time grid, no time-stamp pillars.

Non-idealities, each switchable by its rate (see :class:`EmulatorConfig`):

- per-pixel ON/OFF thresholds drawn once with mismatch sigma;
- a first-order photoreceptor low-pass whose bandwidth grows with intensity;
- a refractory period: after an event the pixel is held in reset and fires
  nothing; on release it memorises the input of that moment (the real reset
  switch), so change during the reset is lost;
- leak: the memorised value decays, firing ON events at ``leak_rate_hz`` on a
  still scene;
- shot noise: Poisson events whose rate falls with intensity, drawn by thinning
  (cost per frame is proportional to the number of noise events, not pixels);
  a noise event resets the pixel like any other event.

Memory does not grow with the sequence: the state is a few (H*W,) tensors.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import torch

from ..errors import OptisimError
from .config import EmulatorConfig
from .stream import MICROSECONDS, Events


def log_intensity(intensity, config: EmulatorConfig):
    """The photoreceptor's log response, linear near zero.

    ``log(I)`` above ``config.linear_intensity`` (I_lin), its tangent below it:
    ``log(I_lin) + I / I_lin - 1``, so 0 maps to ``log(I_lin) - 1`` and the curve is
    continuous with a continuous slope. Use it to reconstruct a pixel's signal from
    its events (each ON event adds the pixel's ON threshold, each OFF event
    subtracts its OFF threshold).

    Args:
        intensity: linear intensity, a numpy array or torch tensor (any shape).
        config: supplies ``linear_intensity``.

    Returns:
        The same type and shape as ``intensity`` (float).

    Example:
        >>> cfg = EmulatorConfig.preset("clean")
        >>> float(log_intensity(np.float32(1.0), cfg)), float(log_intensity(np.float32(0.0), cfg))
        (0.0, -5.605170249938965)
    """
    a = config.linear_intensity
    if isinstance(intensity, torch.Tensor):
        x = intensity if intensity.is_floating_point() else intensity.float()
        out = torch.clamp_min(x, a).log_()
        return out.add_(torch.clamp_max(x, a), alpha=1.0 / a).sub_(1.0)
    x = np.asarray(intensity)
    x = x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)
    return np.log(np.maximum(x, a)) + np.minimum(x, a) / a - 1.0


def _generator(seed_sequence: np.random.SeedSequence) -> torch.Generator:
    gen = torch.Generator(device="cpu")
    gen.manual_seed(int(seed_sequence.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)))
    return gen


class EventEmulator:
    """An array of event pixels fed one frame at a time.

    Args:
        config: the pixel model.
        height, width: the sensor's size in pixels.
        seed: seeds the threshold mismatch, the leak rates and the noise; the same
            seed on the same device gives the same events.
        device: ``"cpu"`` or ``"cuda"`` (any torch device).

    Example:
        >>> emu = EventEmulator(EmulatorConfig.preset("clean"), 1, 2, seed=0)
        >>> emu.reset(np.array([[1.0, 1.0]], np.float32), 0.0)
        >>> ev = emu.feed(np.array([[1.0, np.exp(0.5)]], np.float32), 0.001)
        >>> ev.x.tolist(), ev.p.tolist(), ev.t.tolist()   # two ON events, at 0.4 and 0.8 ms
        ([1, 1], [1, 1], [400, 800])
    """

    def __init__(self, config: EmulatorConfig, height: int, width: int, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        if height <= 0 or width <= 0:
            raise ValueError(f"sensor size must be positive, got {height} x {width}")
        self.config = config
        self.height, self.width = int(height), int(width)
        self.device = torch.device(device)
        mismatch, leak, self._noise_seed = np.random.SeedSequence(seed).spawn(3)
        n = self.height * self.width
        gen = _generator(mismatch)
        self.threshold_on = self._draw_thresholds(config.threshold_on, n, gen)
        self.threshold_off = self._draw_thresholds(config.threshold_off, n, gen)
        self._minus_threshold_off = -self.threshold_off
        self._leak = None
        if config.leak_rate_hz > 0:
            rate = torch.randn(n, generator=_generator(leak)).mul_(config.leak_jitter).add_(1.0).clamp_min_(0.0)
            # The memorised value falls by one ON threshold per leak period.
            self._leak = (rate * config.leak_rate_hz).to(self.device) * self.threshold_on
        self._t: float | None = None

    def _draw_thresholds(self, mean: float, n: int, gen: torch.Generator) -> torch.Tensor:
        cfg = self.config
        if cfg.threshold_sigma == 0:
            return torch.full((n,), mean, device=self.device)
        drawn = torch.randn(n, generator=gen).mul_(cfg.threshold_sigma).add_(mean).clamp_min_(cfg.threshold_min)
        return drawn.to(self.device)

    # -----------------------------------------------------------------------------
    # Streaming interface

    def reset(self, first_frame, t0: float) -> None:
        """Start a sequence: every pixel memorises the log intensity of ``first_frame``.

        With leak on, each pixel starts a random fraction of its leak period in, as a
        sensor that has been running does, so leak events are not synchronised.
        The noise generator restarts from the seed, so a reset replays identically.
        """
        frame = self._as_tensor(first_frame, t0)
        self._noise = _generator(self._noise_seed)
        self._level = log_intensity(frame, self.config)
        self._ref = self._level.clone()
        if self._leak is not None:
            phase = torch.rand(self._ref.shape, generator=self._noise).to(self.device)
            self._ref.sub_(phase * self.threshold_on)
        self._blind_until = None
        if self.config.refractory_period > 0:
            self._blind_until = torch.full_like(self._ref, -math.inf, dtype=torch.float64)
        self._t = float(t0)

    def feed(self, frame, t: float) -> Events:
        """Advance to the frame at time ``t`` (seconds); returns the events of (t_prev, t].

        Args:
            frame: (H, W) linear intensity, numpy array or torch tensor, finite and >= 0.
            t: the frame's time stamp, later than the previous one.
        """
        if self._t is None:
            raise RuntimeError("EventEmulator.feed called before reset(first_frame, t0)")
        t = float(t)
        if not t > self._t:
            raise OptisimError(f"frame times must increase: got t={t:.6f} s after t={self._t:.6f} s")
        frame = self._as_tensor(frame, t)
        cfg = self.config
        t0, dt = self._t, t - self._t

        signal = log_intensity(frame, cfg)
        if cfg.cutoff_hz > 0:
            signal = self._low_pass(signal, frame, dt)
        drift = None if self._leak is None else self._leak * dt
        end = signal if drift is None else signal + drift
        diff = end - self._ref
        candidate = (diff >= self.threshold_on) | (diff <= self._minus_threshold_off)
        if self._blind_until is not None:
            candidate |= self._blind_until > t0
        noise = self._shot_noise(frame, dt) if cfg.shot_noise_rate_hz > 0 else None
        if noise is not None:
            candidate[noise[0]] = True
        idx = torch.nonzero(candidate).squeeze(1)

        events = None
        if len(idx):
            s_free = None
            if self._blind_until is not None:
                s_free = ((self._blind_until[idx] - t0) / dt).clamp_min_(0)
            if noise is not None:
                noise = (torch.searchsorted(idx, noise[0]), noise[1], noise[2])
            j, s, p, ref, s_free = fire(
                self._level[idx], end[idx], self._ref[idx], self.threshold_on[idx], self.threshold_off[idx],
                s_free, cfg.refractory_period / dt, noise)
            self._ref[idx] = ref
            if s_free is not None:
                self._blind_until[idx] = s_free * dt + t0
            events = self._events(idx[j], s, p, t0, dt)
        if drift is not None:
            self._ref.sub_(drift)  # carry the reference to the new frame's time
        self._level = signal
        self._t = t
        return events if events is not None else Events.empty()

    # -----------------------------------------------------------------------------
    # Pieces of a step

    def _as_tensor(self, frame, t: float) -> torch.Tensor:
        x = torch.as_tensor(frame, device=self.device)
        if x.shape != (self.height, self.width):
            raise OptisimError(f"frame at t={t:.6f} s has shape {tuple(x.shape)}, "
                               f"expected ({self.height}, {self.width})")
        x = x.reshape(-1).to(torch.float32)
        lo, hi = (v.item() for v in torch.aminmax(x))
        if math.isnan(lo) or math.isnan(hi):
            raise OptisimError(f"frame at t={t:.6f} s: intensity contains NaN")
        if lo < 0 or math.isinf(hi):
            raise OptisimError(f"frame at t={t:.6f} s: intensity must be finite and non-negative "
                               f"(min {lo:g}, max {hi:g})")
        return x

    def _low_pass(self, signal: torch.Tensor, intensity: torch.Tensor, dt: float) -> torch.Tensor:
        """One step of the photoreceptor: first order, bandwidth rising with intensity."""
        cfg = self.config
        lit = intensity + cfg.linear_intensity
        bandwidth = lit / (lit + cfg.cutoff_intensity)
        # Exact discretisation of dy/dt = 2 pi f (x - y) for a held input.
        alpha = torch.expm1_(bandwidth.mul_(-2 * math.pi * cfg.cutoff_hz * dt)).neg_()
        return torch.addcmul(self._level, alpha, signal - self._level)

    def _shot_noise(self, intensity: torch.Tensor, dt: float):
        """Shot-noise events of this step by thinning: (pixel, time in step 0-1, ON?)."""
        cfg = self.config
        n_pixels = intensity.numel()
        expected = torch.tensor([cfg.shot_noise_rate_hz * dt * n_pixels], dtype=torch.float64)
        count = int(torch.poisson(expected, generator=self._noise).item())
        if count == 0:
            return None
        pixel = torch.randint(n_pixels, (count,), generator=self._noise)
        s = torch.rand(count, generator=self._noise)
        keep_u = torch.rand(count, generator=self._noise)
        on = torch.rand(count, generator=self._noise) < 0.5
        pixel, s, on = pixel.to(self.device), s.to(self.device), on.to(self.device)
        keep = keep_u.to(self.device) * (intensity[pixel] + cfg.shot_noise_intensity) < cfg.shot_noise_intensity
        pixel, s, on = pixel[keep], s[keep], on[keep]
        if len(pixel) == 0:
            return None
        order = torch.argsort(pixel * 2.0 + s, stable=True)  # by pixel, then time (s < 1)
        return pixel[order], s[order], on[order]

    def _events(self, pixel: torch.Tensor, s: torch.Tensor, p: torch.Tensor, t0: float, dt: float) -> Events:
        t_us = torch.floor(s.double().mul_(dt * MICROSECONDS).add_(t0 * MICROSECONDS + 1e-6)).long()
        t_us, order = torch.sort(t_us, stable=True)
        pixel = pixel[order].cpu().numpy()
        y, x = np.divmod(pixel, self.width)
        return Events(x.astype(np.uint16), y.astype(np.uint16), t_us.cpu().numpy(),
                      p[order].cpu().numpy().astype(np.uint8))


def fire(start: torch.Tensor, end: torch.Tensor, ref: torch.Tensor, th_on: torch.Tensor, th_off: torch.Tensor,
         s_free: torch.Tensor | None, refractory: float, noise=None):
    """The events of one frame step for a set of pixels (all arguments (M,) tensors).

    ``E(s) = start + (end - start) s`` for s in [0, 1] is each pixel's photoreceptor
    output over the step; ``ref`` the memorised value. A pixel fires when
    ``E - ref`` reaches ``th_on`` or ``-th_off``; then it is blind for ``refractory``
    (a fraction of the step) and memorises ``E`` at release. With no refractory
    period, all crossings up to the next noise event are emitted at once.

    Args:
        s_free: float64, when each pixel's reset releases (0 if not blind, > 1 if
            blind all step), or None when there is no refractory period.
        noise: None or (compact pixel index, s, is_on) of shot-noise events, sorted
            by pixel then time.

    Returns:
        (j, s, p, ref, s_free): per event the compact pixel index, time in the step
        and polarity (uint8, 1 = ON), then the new memorised values and releases.
    """
    device = ref.device
    slope = end - start
    out_j, out_s, out_p = [], [], []
    refractory_on = s_free is not None
    if refractory_on:
        released = (s_free > 0) & (s_free <= 1)
        if released.any():
            ref = torch.where(released, torch.addcmul(start, slope, s_free.float()), ref)
        active = torch.nonzero(s_free <= 1).squeeze(1)
    else:
        active = None  # all pixels, without copying
    if noise is not None:
        noise_j, noise_s, noise_on = noise

    def pick(x: torch.Tensor) -> torch.Tensor:
        return x if active is None else x[active]

    def store(r: torch.Tensor) -> torch.Tensor:
        if active is None:
            return r
        ref[active] = r
        return ref

    def emit(j: torch.Tensor, s: torch.Tensor, p: torch.Tensor) -> None:
        out_j.append(j)
        out_s.append(s)
        out_p.append(p)

    while active is None or len(active):
        a, k, r = pick(start), pick(slope), pick(ref)
        s_noise = None
        if noise is not None and len(noise_j):
            if refractory_on:  # noise during a reset is lost
                alive = noise_s >= s_free[noise_j]
                noise_j, noise_s, noise_on = noise_j[alive], noise_s[alive], noise_on[alive]
            first = torch.full((len(ref),), math.inf, device=device)
            first.scatter_reduce_(0, noise_j, noise_s, reduce="amin")
            s_noise = pick(first)
        # The segment searched runs to the pixel's next noise event or the step's end.
        e_end = a + k if s_noise is None else torch.addcmul(a, k, s_noise.clamp_max(1))
        rise = e_end - r
        t_on, t_off = pick(th_on), pick(th_off)
        n_on = torch.floor(rise / t_on).clamp_min_(0)
        n_off = torch.floor(rise.neg_() / t_off).clamp_min_(0)
        if refractory_on:
            n_on.clamp_max_(1)
            n_off.clamp_max_(1)
        step = torch.where(n_on > 0, t_on, -t_off)
        count = (n_on + n_off).long()
        index = torch.arange(len(r), device=device) if active is None else active

        # Crossings n = 1..count at levels r + n * step, each at its own time.
        fired = torch.nonzero(count).squeeze(1)
        s_cross = None
        if len(fired):
            c = count[fired]
            rep = torch.repeat_interleave(fired, c)
            nth = torch.arange(len(rep), device=device) - torch.repeat_interleave(torch.cumsum(c, 0) - c, c) + 1
            level = torch.addcmul(r[rep], step[rep], nth.to(r.dtype))
            s_cross = ((level - a[rep]) / k[rep]).clamp_(0, 1)
            emit(index[rep], s_cross, (step[rep] > 0).to(torch.uint8))
            r = torch.addcmul(r, step, count.to(r.dtype))

        by_noise = None
        if s_noise is not None:
            by_noise = s_noise <= 1
            if refractory_on:
                by_noise &= count == 0  # a crossing came first
            if by_noise.any():
                sel, s_hit = index[by_noise], s_noise[by_noise]
                taken = torch.searchsorted(noise_j, sel)  # each pixel's first remaining noise event
                emit(sel, s_hit, noise_on[taken].to(torch.uint8))
                keep = torch.ones(len(noise_j), dtype=torch.bool, device=device)
                keep[taken] = False
                noise_j, noise_s, noise_on = noise_j[keep], noise_s[keep], noise_on[keep]
            else:
                by_noise = None

        if not refractory_on:
            if by_noise is None:
                ref = store(r)
                break
            # After a noise event the pixel memorises the input there and goes on.
            r = r.clone()
            r[by_noise] = torch.addcmul(a[by_noise], k[by_noise], s_noise[by_noise])
            ref = store(r)
            active = index[by_noise]
            continue

        # With a refractory period a pixel fires once per round, then is reset.
        s_fire = torch.full((len(r),), math.inf, dtype=torch.float64, device=device)
        if s_cross is not None:
            s_fire[fired] = s_cross.double()
        if by_noise is not None:
            s_fire[by_noise] = s_noise[by_noise].double()
        went = torch.nonzero(s_fire < math.inf).squeeze(1)
        release = s_fire[went] + refractory
        s_free[index[went]] = release
        back = release <= 1
        went_back = went[back]
        r = r.clone()
        r[went_back] = torch.addcmul(a[went_back], k[went_back], release[back].float())
        ref = store(r)
        active = index[went_back]

    if out_j:
        return torch.cat(out_j), torch.cat(out_s), torch.cat(out_p), ref, s_free
    empty = torch.empty(0, device=device)
    return empty.long(), empty, empty.to(torch.uint8), ref, s_free


def emulate(frames: Iterable, config: EmulatorConfig, seed: int = 0, device: str = "cpu") -> Events:
    """Emulate a whole sequence of ``(t, frame)`` pairs; the first frame resets the pixels.

    Example:
        >>> frames = [(0.0, np.ones((2, 2), np.float32)), (0.01, np.full((2, 2), 2.0, np.float32))]
        >>> len(emulate(frames, EmulatorConfig.preset("clean")))   # log 2 / 0.2 = 3.47: 3 per pixel
        12
    """
    it = iter(frames)
    try:
        t0, first = next(it)
    except StopIteration:
        return Events.empty()
    first = torch.as_tensor(first)
    emu = EventEmulator(config, first.shape[0], first.shape[1], seed=seed, device=device)
    emu.reset(first, t0)
    return Events.concatenate([emu.feed(frame, t) for t, frame in it])
