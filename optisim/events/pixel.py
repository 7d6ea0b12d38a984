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

Memory does not grow with the sequence: the state is a few (H*W,) tensors. A step
touches every pixel once (log response, comparison with the memorised value), then
works only on the pixels that fire (:func:`optisim.events.step.fire`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from functools import partial

import numpy as np
import torch

from ..errors import OptisimError
from .config import EmulatorConfig
from .step import above, fire, min_max, outside, true_indices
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
        >>> ev = emu.feed(np.array([[1.0, np.exp(0.45)]], np.float32), 0.001)
        >>> ev.x.tolist(), ev.p.tolist(), ev.t.tolist()   # ON at 444.4 and 888.9 us
        ([1, 1], [1, 1], [444, 888])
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
        self._y_of, self._x_of = (a.astype(np.uint16).ravel() for a in np.indices((self.height, self.width)))
        self._t: float | None = None

    def _draw_thresholds(self, mean: float, n: int, gen: torch.Generator) -> torch.Tensor:
        cfg = self.config
        if cfg.threshold_sigma == 0:
            return torch.full((n,), mean, device=self.device)
        drawn = torch.randn(n, generator=gen).mul_(cfg.threshold_sigma).add_(mean).clamp_min_(cfg.threshold_min)
        return drawn.to(self.device)

    # -----------------------------------------------------------------------------
    # Streaming interface

    @torch.inference_mode()  # events are not differentiated: skip autograd bookkeeping
    def reset(self, first_frame, t0: float, seed: int | None = None) -> None:
        """Start a sequence: every pixel memorises the log intensity of ``first_frame``.

        The sensor (thresholds, leak rates) stays; one emulator serves many sequences.
        With leak on, each pixel starts a random fraction of its leak period in, as a
        sensor that has been running does, so leak events are not synchronised.

        Args:
            first_frame: (H, W) linear intensity at ``t0``.
            t0: its time, seconds.
            seed: seeds this sequence's noise and leak phases; None replays the
                emulator's own, so a reset with the same frames gives the same events.
        """
        frame = self._as_tensor(first_frame, t0)
        self._noise = _generator(self._noise_seed if seed is None else np.random.SeedSequence(seed).spawn(3)[2])
        self._level = log_intensity(frame, self.config)
        self._ref = self._level.clone()
        if self._leak is not None:
            phase = torch.rand(self._ref.shape, generator=self._noise).to(self.device)
            self._ref.sub_(phase * self.threshold_on)
        self._blind_until = None
        if self.config.refractory_period > 0:
            self._blind_until = torch.full_like(self._ref, -math.inf, dtype=torch.float64)
        self._t = self._leak_since = float(t0)  # leak counted from here

    @torch.inference_mode()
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
        # Leak lowers the memorised values at a steady rate; the same as raising the
        # pixel's output by the leak since the reset, which touches one array, not two.
        leak_t0 = t0 - self._leak_since
        end = signal if self._leak is None else torch.add(signal, self._leak, alpha=t - self._leak_since)
        candidate = outside(end - self._ref, self.threshold_on, self._minus_threshold_off)
        if self._blind_until is not None:
            candidate |= above(self._blind_until, t0)  # still held in reset, or released in this step
        noise = self._shot_noise(frame, dt) if cfg.shot_noise_rate_hz > 0 else None
        if noise is not None:
            candidate[noise[0]] = True
        idx = true_indices(candidate)

        events = Events.empty()
        if len(idx):
            take = partial(torch.index_select, dim=0, index=idx)
            s_free = None
            if self._blind_until is not None:
                s_free = ((take(self._blind_until) - t0) / dt).clamp_min_(0)
            if noise is not None:
                noise = (torch.searchsorted(idx, noise[0]), noise[1], noise[2])
            start = take(self._level)
            if self._leak is not None:
                start.add_(take(self._leak), alpha=leak_t0)
            j, s, p, ref, s_free = fire(start, take(end), take(self._ref), take(self.threshold_on),
                                        take(self.threshold_off), s_free, cfg.refractory_period / dt, noise)
            self._ref.index_copy_(0, idx, ref)
            if s_free is not None:
                self._blind_until.index_copy_(0, idx, s_free * dt + t0)
            if len(j):
                events = self._events(idx, j, s, p, t0, dt)
        if self._leak is not None and t - self._leak_since > 1.0:  # keep the values small (float32)
            self._ref.sub_(self._leak, alpha=t - self._leak_since)
            self._leak_since = t
        self._level = signal
        self._t = t
        return events

    # -----------------------------------------------------------------------------
    # Pieces of a step

    def _as_tensor(self, frame, t: float) -> torch.Tensor:
        x = torch.as_tensor(frame, device=self.device)
        if x.shape != (self.height, self.width):
            raise OptisimError(f"frame at t={t:.6f} s has shape {tuple(x.shape)}, "
                               f"expected ({self.height}, {self.width})")
        x = x.reshape(-1).to(torch.float32)
        lo, hi = min_max(x)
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
        bandwidth = lit.div_(lit + cfg.cutoff_intensity)
        # Exact discretisation of dy/dt = 2 pi f (x - y) for a held input:
        # y += (1 - exp(-2 pi f dt)) (x - y).
        decay = torch.expm1_(bandwidth.mul_(-2 * math.pi * cfg.cutoff_hz * dt))
        return torch.addcmul(self._level, decay, signal - self._level, value=-1.0)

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
        order = torch.argsort(pixel.double() * 2 + s.double())  # by pixel, then time (s < 1)
        return pixel[order], s[order], on[order]

    def _events(self, idx: torch.Tensor, j: torch.Tensor, s: torch.Tensor, p: torch.Tensor, t0: float,
                dt: float) -> Events:
        """Events of pixels ``idx[j]`` at times ``t0 + s dt``, stamped and sorted by time.

        An event at time t gets the tick ``ceil(t) - 1`` microseconds: the frame step
        (t0, t1] maps onto the ticks [t0, t1), so a window [a, b) holds exactly the
        events of the frame steps between a and b.
        """
        t0_us = t0 * MICROSECONDS
        base = math.floor(t0_us + 1e-6)
        # Ticks counted from the step's first, ceil(t) - 1 = ceil(t - 1): small integers,
        # sorted by a radix sort.
        tick = (s * (dt * MICROSECONDS)).add_(t0_us - base - 1 - 1e-6).ceil_().clamp_min_(0).cpu().numpy()
        tick = tick.astype(np.uint16 if dt * MICROSECONDS < 65535 else np.int64)
        order = np.argsort(tick, kind="stable")
        pixel = idx.cpu().numpy()[j.cpu().numpy()[order]]
        t = np.add(tick[order], base, dtype=np.int64)
        return Events(self._x_of[pixel], self._y_of[pixel], t, p.cpu().numpy()[order])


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
