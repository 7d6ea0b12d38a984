"""Rendering with Mitsuba 3: variant choice, coded-aperture sensor, projector, scenes, PSFs."""

from .variant import choose_variant, llvm_status, use_variant

__all__ = ["choose_variant", "llvm_status", "use_variant"]
