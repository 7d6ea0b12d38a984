"""The bank's motion phases: a composed sample draws one phase for all its depths, so
every depth of a phase (and the background) must be seen over the same window."""

from __future__ import annotations

from optisim.factory import bank
from optisim.factory.recipe import load_recipe


class _NoFrames:
    def __init__(self, *args, **kwargs):
        pass

    def images(self):
        return iter(())


def window_starts(monkeypatch, recipe) -> dict[int, set[float]]:
    """The window start each bank entry is rendered over, by phase (nothing rendered)."""
    import optisim.render.frame as frame_module
    import optisim.render.sequence as sequence_module

    monkeypatch.setattr(bank, "events_to_frame", lambda frames, recipe, h, w, seed, start: start)
    monkeypatch.setattr(bank, "noise_frame", lambda recipe, camera, seed, start: start)
    monkeypatch.setattr(bank, "wall_psf", lambda *args: None)
    monkeypatch.setattr(frame_module, "scene_renderer", lambda *args: None)
    monkeypatch.setattr(sequence_module, "SequenceRenderer", _NoFrames)
    starts: dict[int, set[float]] = {}
    for entry in bank.bank_entries(recipe):
        starts.setdefault(entry.phase, set()).add(bank.render_entry(recipe, entry))
    return starts


def test_every_depth_of_a_phase_shares_one_window(monkeypatch):
    recipe = load_recipe("quick", ["bank.phases=5", "bank.depth_count=4"])
    starts = window_starts(monkeypatch, recipe)
    assert sorted(starts) == list(range(5))
    assert all(len(s) == 1 for s in starts.values()), starts


def test_phases_are_stratified_over_the_servo_period(monkeypatch):
    recipe = load_recipe("quick", ["bank.phases=6", "bank.depth_count=2"])
    period = 1.0 / recipe.motion.frequency
    starts = window_starts(monkeypatch, recipe)
    for phase, (start,) in starts.items():
        offset = (start - recipe.sequence.start) / period
        assert phase / 6 <= offset < (phase + 1) / 6, (phase, offset)


def test_wall_albedos_are_log_uniform_over_the_range():
    """Equal brightness ratios equally often: the median draw is the range's geometric
    mean, and as many draws fall in each decade-like half of the log range."""
    import numpy as np

    rng = np.random.default_rng(0)
    draws = np.array([bank.wall_albedo((0.1, 0.9), rng) for _ in range(4000)])
    assert draws.min() >= 0.1 and draws.max() <= 0.9
    assert abs(np.median(draws) - 0.3) < 0.015  # sqrt(0.1 * 0.9); a uniform draw's median is 0.5
    assert abs(np.mean(draws < 0.3) - 0.5) < 0.03


def test_the_banks_psfs_do_not_depend_on_the_machines_blas_threads():
    """A threaded matrix product sums in an order set by its thread count; the bank's PSF
    stack (which composition blurs coverage with) is computed on one thread, as the
    tasks' are, so a bank is the same on a 2-core and a 64-core machine."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    recipe = load_recipe("quick", ["bank.depth_count=3"])
    stacks = []
    for threads in (2, 1):
        bank.wall_psf.cache_clear()
        with threadpool_limits(limits=threads):
            stacks.append(bank.depth_psfs(recipe))
    assert np.array_equal(*stacks)
