"""A gallery figure of masks with their open area and f-numbers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from ..io import atomic_path
from .core import Aperture


def aperture_numbers(aperture: Aperture, focal_length_mm: float) -> dict[str, float]:
    """The figures ``optisim aperture info`` prints and the gallery shows."""
    return {
        "open_area_mm2": aperture.open_area_mm2,
        "open_fraction": aperture.open_fraction,
        "bounding_radius_mm": aperture.bounding_radius_mm,
        "f_number": aperture.f_number(focal_length_mm),
        "light_f_number": aperture.light_f_number(focal_length_mm),
    }


def save_gallery(apertures: Sequence[Aperture], path: str | Path, focal_length_mm: float = 16.0,
                 resolution: int = 360) -> Path:
    """Draw the masks side by side (white = open) as a PNG, written atomically.

    Each panel shows the mask as seen from the sensor, its 9 mm frame, its open area,
    and its geometric and light f-numbers on a lens of ``focal_length_mm``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(3, len(apertures))
    rows = math.ceil(len(apertures) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.7 * rows), squeeze=False)
    for ax in axes.flat[len(apertures):]:
        ax.axis("off")
    for ax, aperture in zip(axes.flat, apertures):
        half = aperture.frame_diameter_mm / 2
        ax.imshow(aperture.raster(resolution), cmap="gray", vmin=0, vmax=1, extent=(-half, half, -half, half),
                  interpolation="antialiased")
        ax.add_patch(plt.Circle((0, 0), half, fill=False, color="tab:red", lw=0.8, ls="--"))
        n = aperture_numbers(aperture, focal_length_mm)
        ax.set_title(aperture.name, fontsize=11, fontweight="bold")
        ax.set_xlabel(f"A = {n['open_area_mm2']:.2f} mm$^2$ ({100 * n['open_fraction']:.0f} %)\n"
                      f"f/{n['f_number']:.2f}, light f/{n['light_f_number']:.2f}", fontsize=9)
        ax.set_xticks([-half, 0, half])
        ax.set_yticks([-half, 0, half])
        ax.tick_params(labelsize=7)
    fig.suptitle(f"Apertures seen from the sensor (white = open, mm); f-numbers at f = {focal_length_mm:g} mm",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=150)
    plt.close(fig)
    return path
