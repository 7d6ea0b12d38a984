"""Choosing the Mitsuba variant at run time, and checking libLLVM before it can abort.

``cuda_ad_mono`` where a CUDA device works, else ``llvm_ad_mono``; the scalar variant
only when asked for. Mitsuba's LLVM backend needs libLLVM >= 16: with Debian 12's
LLVM 14/15 it dies with "LLVM ERROR: Cannot select ... fminimum" the first time a
kernel compiles, so the version is checked here first and reported in one line.
"""

from __future__ import annotations

import ctypes.util
import os
import re
import subprocess
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ..errors import OptisimError

MIN_LLVM = 16
FIX = "install it with 'apt-get install libllvm19' (or run ./setup.sh)"
#: Names accepted by :func:`use_variant`, in the order 'auto' tries the real ones.
VARIANTS = {"cuda": "cuda_ad_mono", "llvm": "llvm_ad_mono", "scalar": "scalar_rgb"}


@dataclass(frozen=True)
class LLVMStatus:
    """What libLLVM drjit will load: the newest one found, its major version, a verdict."""

    path: str | None
    version: int | None

    @property
    def ok(self) -> bool:
        return self.version is not None and self.version >= MIN_LLVM

    def message(self) -> str:
        if self.path is None:
            return f"no libLLVM found: Mitsuba's LLVM backend needs libLLVM >= {MIN_LLVM}; {FIX}"
        if not self.ok:
            return (f"libLLVM {self.version} is too old ({self.path}): Mitsuba's LLVM backend needs "
                    f"libLLVM >= {MIN_LLVM}; {FIX}")
        return f"libLLVM {self.version} ({self.path})"


def _major(name: str) -> int | None:
    m = re.search(r"libLLVM(?:-|\.so\.)(\d+)", name)
    return int(m.group(1)) if m else None


@lru_cache(maxsize=1)
def llvm_status() -> LLVMStatus:
    """Locate libLLVM the way drjit does: ``DRJIT_LIBLLVM_PATH``, else the linker cache."""
    forced = os.environ.get("DRJIT_LIBLLVM_PATH")
    if forced:
        if not Path(forced).exists():
            return LLVMStatus(None, None)
        real = os.path.realpath(forced)
        return LLVMStatus(forced, _major(os.path.basename(real)) or _major(forced))
    candidates: dict[str, int] = {}
    try:
        listing = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, check=False).stdout
    except OSError:
        listing = ""
    for line in listing.splitlines():
        if "libLLVM" in line and "=>" in line:
            path = line.split("=>")[-1].strip()
            major = _major(os.path.basename(path)) or _major(os.path.basename(os.path.realpath(path)))
            if major is not None:
                candidates[path] = major
    if not candidates and (found := ctypes.util.find_library("LLVM")):
        candidates[found] = _major(found) or 0
    if not candidates:
        return LLVMStatus(None, None)
    path = max(candidates, key=lambda p: candidates[p])
    return LLVMStatus(path, candidates[path])


def _cuda_works() -> bool:
    import drjit as dr

    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # no driver, no device: not an error, just no CUDA
        return False


def _prepare_llvm() -> None:
    status = llvm_status()
    if not status.ok:
        raise OptisimError(status.message())
    # Point drjit at the library we checked, so it cannot pick an older one.
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", str(status.path))


def choose_variant(requested: str | None = None) -> str:
    """The Mitsuba variant for ``requested`` ('auto', 'cuda', 'llvm', 'scalar' or a full
    variant name); ``None`` reads ``OPTISIM_VARIANT`` and defaults to 'auto'."""
    requested = (requested or os.environ.get("OPTISIM_VARIANT") or "auto").strip()
    if requested == "auto":
        if _cuda_works():
            return VARIANTS["cuda"]
        _prepare_llvm()
        return VARIANTS["llvm"]
    variant = VARIANTS.get(requested, requested)
    if variant.startswith("llvm_"):
        _prepare_llvm()
    elif variant.startswith("cuda_") and not _cuda_works():
        raise OptisimError(f"variant {variant}: no working CUDA device here; use --variant llvm")
    return variant


def render_threads() -> int:
    """CPU threads for Mitsuba's LLVM backend: ``OPTISIM_THREADS``, default 1.

    One thread per process makes a render a pure function of its seed: with several
    threads, the order of floating-point splat additions varies from run to run and so
    do the last bits of the image. Parallelism comes from worker processes instead.
    """
    raw = os.environ.get("OPTISIM_THREADS", "1")
    try:
        threads = int(raw)
    except ValueError:
        raise OptisimError(f"OPTISIM_THREADS={raw!r}: expected a number of threads") from None
    if threads < 1:
        raise OptisimError(f"OPTISIM_THREADS={raw!r}: expected at least 1")
    return threads


def use_variant(requested: str | None = None) -> str:
    """Select and activate the variant (see :func:`choose_variant`); returns its name."""
    variant = choose_variant(requested)
    import drjit as dr
    import mitsuba as mi

    if variant not in mi.variants():
        raise OptisimError(f"variant {variant!r} is not in this Mitsuba build (has {', '.join(mi.variants())})")
    if mi.variant() != variant:
        mi.set_variant(variant)
    if variant.startswith("llvm_") and dr.thread_count() != render_threads():
        dr.set_thread_count(render_threads())
    return variant


def default_preset(variant: str) -> str:
    """Camera preset for a variant: full resolution on the GPU, the small one on the CPU."""
    return "full" if variant.startswith("cuda_") else "small"
