"""One progress bar style for every long-running stage."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import TypeVar

from tqdm.auto import tqdm

T = TypeVar("T")


def progress(items: Iterable[T] | None = None, *, total: int | None = None, desc: str = "", unit: str = "it",
             initial: int = 0, enabled: bool = True) -> tqdm:
    """A tqdm bar on stderr showing count, rate and time left; ``enabled=False`` hides it.

    ``initial`` counts work already done (a resumed build) without skewing the rate.
    ``TQDM_DISABLE=1`` in the environment hides every bar (logs, batch jobs).
    """
    # tqdm reads TQDM_DISABLE only as a default, which an explicit `disable` overrides
    hidden = not enabled or os.environ.get("TQDM_DISABLE", "").lower() in ("1", "true", "yes")
    return tqdm(items, total=total, desc=desc, unit=unit, initial=initial, disable=hidden,
                dynamic_ncols=True, smoothing=0.1, leave=True)
