"""Small previews of rendered intensity for people: a shared tone map and an animated GIF."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def tone_map(image: np.ndarray, white: float) -> np.ndarray:
    """Linear intensity to 8-bit grey with a square-root curve (dim dot tails stay visible)."""
    scaled = np.sqrt(np.clip(image / max(white, 1e-30), 0.0, 1.0))
    return (scaled * 255 + 0.5).astype(np.uint8)


class GifWriter:
    """Collects 8-bit frames (downscaled to at most ``max_width``) for an animated GIF.

    The white point is fixed by the first frame, so brightness changes stay visible.
    """

    def __init__(self, max_width: int = 640, frame_ms: int = 80) -> None:
        self.max_width = max_width
        self.frame_ms = frame_ms
        self.white: float | None = None
        self.frames: list[np.ndarray] = []

    def add(self, image: np.ndarray) -> None:
        if self.white is None:
            self.white = float(np.percentile(image, 99.5)) or float(image.max()) or 1.0
        step = max(1, int(np.ceil(image.shape[1] / self.max_width)))
        self.frames.append(tone_map(image[::step, ::step], self.white))

    def save(self, path: Path) -> None:
        from PIL import Image

        if not self.frames:
            return
        images = [Image.fromarray(f) for f in self.frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=self.frame_ms, loop=0)
