"""``optisim doctor``: what this machine can render with, in a few lines."""

from __future__ import annotations

import argparse

ORDER = 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="check the installation (libLLVM, Mitsuba variant, torch)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import platform

    from ..render.variant import choose_variant, llvm_status

    print(f"python   {platform.python_version()}")
    status = llvm_status()
    print(f"libLLVM  {status.message()}")
    try:
        import mitsuba as mi

        print(f"mitsuba  {mi.__version__}, variant {choose_variant()}")
    except Exception as err:  # report, do not crash: this is the diagnostic command
        print(f"mitsuba  unavailable: {err}")
        return 1
    import torch

    device = "cuda" if torch.cuda.is_available() else "cpu"
    print(f"torch    {torch.__version__} ({device})")
    return 0 if status.ok else 1
