"""The timer the benchmarks share: the best of repeated calls, the one least disturbed by
other load on the machine."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_seconds(fn: Callable[[], object], repeats: int, *, warm_up: bool = True) -> float:
    """Best of ``repeats`` timed calls, after one untimed call where ``warm_up`` (allocator,
    caches, a runtime's first-call set-up)."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
