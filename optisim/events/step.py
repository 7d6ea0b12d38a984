"""One frame step of an array of event pixels, solved in closed form.

Within a step the photoreceptor output of a pixel is linear in time, so its
threshold crossings are evenly spaced and all of them are found at once; noise
events cut the step into segments that start from known states. See :func:`fire`.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import numpy as np
import torch

# On the CPU, boolean results and their indices come from numpy views of the same
# memory: torch's CPU kernels for these are several times slower.


def outside(diff: torch.Tensor, upper: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
    """``diff >= upper or diff <= lower``, element-wise."""
    if diff.device.type == "cpu":
        d = diff.numpy()
        return torch.from_numpy((d >= upper.numpy()) | (d <= lower.numpy()))
    return (diff >= upper) | (diff <= lower)


def above(x: torch.Tensor, value: float) -> torch.Tensor:
    """``x > value``, element-wise."""
    if x.device.type == "cpu":
        return torch.from_numpy(x.numpy() > value)
    return x > value


def true_indices(mask: torch.Tensor) -> torch.Tensor:
    """Indices of the true entries of a 1-D boolean tensor."""
    if mask.device.type == "cpu":
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return torch.nonzero(mask).squeeze(1)


def min_max(x: torch.Tensor) -> tuple[float, float]:
    """Smallest and largest entry (NaN if any is NaN)."""
    if x.device.type == "cpu":
        a = x.numpy()
        return float(a.min()), float(a.max())
    lo, hi = torch.aminmax(x)
    return lo.item(), hi.item()


def fire(start: torch.Tensor, end: torch.Tensor, ref: torch.Tensor, th_on: torch.Tensor, th_off: torch.Tensor,
         s_free: torch.Tensor | None, refractory: float, noise=None):
    """The events of one frame step for a set of pixels (all arguments (M,) tensors).

    ``E(s) = start + (end - start) s`` for s in [0, 1] is each pixel's photoreceptor
    output over the step, ``ref`` the memorised value. A pixel fires when
    ``E - ref`` reaches ``th_on`` or ``-th_off``; it is then blind for
    ``refractory`` (a fraction of the step) and memorises ``E`` at release.

    A pixel's noise events cut its step into segments, and each segment starts from
    a state known in advance (the reset after its noise event), so all segments are
    solved at once. As ``E`` is linear, a segment's crossings are evenly spaced,
    a threshold's worth of change plus the refractory period apart. Only a noise
    event that falls in the reset after a crossing (and is lost) merges two segments
    and needs another pass.

    Args:
        s_free: float64 time at which each pixel's reset releases (0 if not blind,
            above 1 if blind all step), or None without a refractory period.
        noise: None or (compact pixel index, s, is_on) of shot-noise events, sorted
            by pixel then time.

    Returns:
        (j, s, p, ref, s_free): per event the compact pixel index, time in the step
        and polarity (uint8, 1 = ON), then the new memorised values and releases.

    Example:
        >>> t = torch.tensor
        >>> th = t([0.2, 0.2])
        >>> j, s, p, ref, _ = fire(t([0.0, 0.0]), t([0.5, -0.3]), t([0.0, 0.0]), th, th, None, 0.0)
        >>> j.tolist(), [round(x, 6) for x in s.tolist()], p.tolist(), [round(x, 6) for x in ref.tolist()]
        ([0, 0, 1], [0.4, 0.8, 0.666667], [1, 1, 0], [0.4, -0.2])
    """
    slope = end - start
    if s_free is not None:  # resets released in this step memorise the input then
        released = (s_free > 0) & (s_free <= 1)
        ref = torch.where(released, torch.addcmul(start, slope, s_free.clamp_max(1).float()), ref)
    if noise is not None:
        noise_j, noise_s, noise_on = noise
        if s_free is not None:  # noise during a reset carried over from the last step is lost
            alive = true_indices(noise_s.double() >= s_free.index_select(0, noise_j))
            noise = tuple(x.index_select(0, alive) for x in noise)
        if not len(noise[0]):
            noise = None
    if noise is None or s_free is None:
        return _solve(start, slope, ref, th_on, th_off, s_free, refractory, noise)

    # One pass for all; pixels where a noise event fell in a reset are solved again
    # without it (their noise may take several passes), the others' results stand.
    noise_j, noise_s, noise_on = noise
    seg = _segments(start, slope, ref, th_on, th_off, s_free, refractory, noise_j, noise_s)
    lost = seg.lost_noise(noise_j)
    j, s, p, new_ref, new_free = _finish(seg, noise_j, noise_s, noise_on, refractory=True)
    if not bool(lost.any()):
        return j, s, p, new_ref, new_free
    redo = torch.unique_consecutive(noise_j[lost])
    in_redo = torch.zeros(len(ref), dtype=torch.bool, device=ref.device)
    in_redo[redo] = True
    stay = true_indices(~in_redo.index_select(0, j))
    kept = true_indices(~lost & in_redo.index_select(0, noise_j))
    sub_noise = (torch.searchsorted(redo, noise_j.index_select(0, kept)), noise_s.index_select(0, kept),
                 noise_on.index_select(0, kept))
    take = partial(torch.index_select, dim=0, index=redo)
    j2, s2, p2, ref2, free2 = _solve(take(start), take(slope), take(ref), take(th_on), take(th_off),
                                     take(s_free), refractory, sub_noise if len(kept) else None)
    new_ref.index_copy_(0, redo, ref2)
    new_free.index_copy_(0, redo, free2)
    keep = partial(torch.index_select, dim=0, index=stay)
    return (torch.cat([keep(j), redo.index_select(0, j2)]), torch.cat([keep(s), s2]), torch.cat([keep(p), p2]),
            new_ref, new_free)


def _solve(start, slope, ref, th_on, th_off, s_free, refractory, noise=None):
    """:func:`fire` for pixels whose releases are applied and whose noise is alive."""
    noise_j = noise_s = noise_on = None
    if noise is not None:
        noise_j, noise_s, noise_on = noise
    while True:
        seg = _segments(start, slope, ref, th_on, th_off, s_free, refractory, noise_j, noise_s)
        if noise_j is None or s_free is None:
            break
        lost = seg.lost_noise(noise_j)
        if not bool(lost.any()):
            break
        keep = ~lost
        noise_j, noise_s, noise_on = noise_j[keep], noise_s[keep], noise_on[keep]
        if not len(noise_j):
            noise_j = noise_s = noise_on = None
    return _finish(seg, noise_j, noise_s, noise_on, s_free is not None)


def _finish(seg, noise_j, noise_s, noise_on, refractory: bool):
    """The events of solved segments (crossings, then noise events) and the final state."""
    j, s, p = seg.crossings()
    if noise_j is not None:
        j, s = torch.cat([j, noise_j]), torch.cat([s, noise_s.double()])
        p = torch.cat([p, noise_on.to(torch.uint8)])
    ref, s_free = seg.final_state(refractory)
    return j, s, p, ref, s_free


def _no_events(device: torch.device):
    empty = torch.empty(0, dtype=torch.float64, device=device)
    return empty.long(), empty, empty.to(torch.uint8)


@dataclasses.dataclass
class _Segments:
    """Solved segments (one per pixel, then one per noise event), (S,) tensors."""

    a: torch.Tensor
    """Pixel output at the step's start, E(0)."""
    k: torch.Tensor
    """Its change over the step: E(s) = a + k s."""
    ref: torch.Tensor
    """Memorised value at the segment's start."""
    up: torch.Tensor
    """Whether the pixel's output rises (its crossings are ON)."""
    step: torch.Tensor
    """Change in memorised value per crossing: +ON or -OFF threshold."""
    s_first: torch.Tensor
    """Time of the segment's first crossing (inf: none)."""
    period: torch.Tensor
    """Time between its crossings (plus the refractory period)."""
    count: torch.Tensor
    """Its number of crossings (int64)."""
    pixel: torch.Tensor | None
    """Each segment's pixel (None: segment i is pixel i)."""
    last: torch.Tensor | None
    """Each pixel's last segment (None: its only one)."""
    previous: torch.Tensor | None
    """The segment before each noise event's."""
    blind_after: torch.Tensor | None
    """Release of the reset after the segment's last event (float64), with a
    refractory period."""
    noise_s: torch.Tensor | None
    """Time of each noise event."""

    def crossings(self):
        """(segment's pixel, s as float64, polarity) of every threshold crossing."""
        count = self.count
        n = int(count.sum())
        if n == 0:
            return _no_events(count.device)
        rep = torch.repeat_interleave(count, output_size=n)  # each crossing's segment
        take = partial(torch.index_select, dim=0, index=rep)
        # Crossing i (over all segments) is number i - first of its segment, whose
        # crossings start at i = first: s = s_first + period (i - first).
        first = (torch.cumsum(count, 0) - count).double()
        period = self.period.double()
        base = self.s_first.double() - first * period
        s = torch.addcmul(take(base), take(period), torch.arange(n, dtype=torch.float64, device=count.device))
        pixel = rep if self.pixel is None else take(self.pixel)
        return pixel, s.clamp_(0, 1), take(self.up.to(torch.uint8))

    def lost_noise(self, noise_j: torch.Tensor) -> torch.Tensor:
        """Each pixel's first noise event that falls in the reset after the previous
        segment's last event (later ones were judged against a segment that is gone)."""
        lost = self.blind_after.index_select(0, self.previous) > self.noise_s.double()
        before = torch.cumsum(lost, 0) - lost.long()
        first_of_pixel = torch.searchsorted(noise_j, noise_j)
        return lost & (before == before.index_select(0, first_of_pixel))

    def final_state(self, refractory: bool):
        """Memorised values and releases after the step, from each pixel's last segment."""
        take = (lambda x: x) if self.last is None else partial(torch.index_select, dim=0, index=self.last)
        count = take(self.count)
        if not refractory:  # at the last crossing's level
            return torch.addcmul(take(self.ref), take(self.step), count.float()), None
        # The input at the release after the last crossing; a release beyond the step
        # is applied in the next one; without crossings, the segment's start value.
        free = take(self.blind_after)
        released = (count > 0) & (free <= 1)
        ref = torch.where(released, torch.addcmul(take(self.a), take(self.k), free.clamp_max(1).float()),
                          take(self.ref))
        return ref, free


def _segments(start, slope, ref, th_on, th_off, s_free, refractory, noise_j, noise_s) -> _Segments:
    """Set up and solve the segments: each pixel's step, cut at its noise events."""
    m = len(ref)
    seg_start = s_free  # when each segment's search begins (a release), None = 0
    seg_end = None  # when it ends (the next noise event), None = 1
    a, k, r, t_on, t_off, pixel, last, previous = start, slope, ref, th_on, th_off, None, None, None
    if noise_j is not None:
        q = len(noise_j)
        device = ref.device
        # A pixel's first segment ends at its first noise event; segment of noise
        # event i ends at the pixel's next one.
        first = torch.ones(m, device=device).scatter_reduce_(0, noise_j, noise_s, reduce="amin")
        same_next = torch.zeros(q, dtype=torch.bool, device=device)
        same_next[:-1] = noise_j[1:] == noise_j[:-1]
        after = torch.ones(q, device=device)
        after[:-1] = torch.where(same_next[:-1], noise_s[1:], 1.0)
        seg_end = torch.cat([first, after])
        pixel = torch.cat([torch.arange(m, device=device), noise_j])
        take = partial(torch.index_select, dim=0, index=noise_j)
        a_n, k_n = take(start), take(slope)
        release = noise_s.double() + refractory  # the noise event's reset
        r_n = torch.addcmul(a_n, k_n, release.clamp_max(1).float())
        a, k = torch.cat([start, a_n]), torch.cat([slope, k_n])
        r = torch.cat([ref, r_n])
        t_on, t_off = torch.cat([th_on, take(th_on)]), torch.cat([th_off, take(th_off)])
        if s_free is not None:
            seg_start = torch.cat([s_free, release])
        # The segment before noise event i: the pixel's first, or that of event i - 1.
        same_prev = torch.zeros(q, dtype=torch.bool, device=device)
        same_prev[1:] = same_next[:-1]
        noise_index = torch.arange(q, device=device)
        previous = torch.where(same_prev, m + noise_index - 1, noise_j)
        # A pixel's last segment: its last noise event's, or its first.
        last = torch.arange(m, device=device)
        last.scatter_reduce_(0, noise_j, m + noise_index, reduce="amax")

    up = k > 0
    step = torch.where(up, t_on, -t_off)
    s_first = ((r + step - a) / k).masked_fill_(k == 0, math.inf)  # a still pixel never crosses
    period = step / k
    if s_free is None:
        e_end = a + k if seg_end is None else torch.addcmul(a, k, seg_end)
        count = torch.floor(e_end.sub_(r).div_(step)).clamp_min_(0)
        blind_after = None
    else:
        period += refractory
        s_first.masked_fill_(seg_start > 1, math.inf)  # blind all step: its memorised value is stale
        stop = 1.0 if seg_end is None else seg_end
        count = torch.floor((stop - s_first) / period).add_(1).clamp_min_(0)
        count = torch.where(s_first <= stop, count, 0)
        # blind until the reset after the segment's last event (or its start's)
        last_event = torch.addcmul(s_first, period, count - 1).double()
        blind_after = torch.where(count > 0, last_event + refractory, seg_start)
    return _Segments(a=a, k=k, ref=r, up=up, step=step, s_first=s_first, period=period, count=count.long(),
                     pixel=pixel, last=last, previous=previous, blind_after=blind_after, noise_s=noise_s)
