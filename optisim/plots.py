"""Figures of the paper reproduced from the optics model.

Fig. 3: the blur sensitivity ds/dZ (Eq. 7) against object distance Z, for several
f-numbers N at f = 35 mm (top) and several focal lengths f at N = 16 (bottom), with
the lens focused at Z_f = 0.5 m.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .errors import OptisimError
from .io import atomic_path, ensure_writable_dir
from .optics import blur_sensitivity

#: Fig. 3, top panel: f-numbers at f = 35 mm.
FIG3_F_NUMBERS = (1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 16.0)
FIG3_FOCAL_LENGTH = 0.035
#: Fig. 3, bottom panel: focal lengths (metres) at N = 16.
FIG3_FOCAL_LENGTHS = (0.008, 0.012, 0.016, 0.025, 0.035, 0.050)
FIG3_F_NUMBER = 16.0


def blur_sensitivity_curves(depths: np.ndarray, focus_distance: float = 0.5) -> dict[tuple[float, float], np.ndarray]:
    """Eq. 7 for every curve of Fig. 3: {(focal length m, f-number): ds/dZ in m per m}.

    Example:
        >>> curves = blur_sensitivity_curves(np.array([1.0]))
        >>> round(float(curves[(0.035, 1.4)][0]) * 1e6)  # um of blur per m at Z = 1 m
        941
    """
    pairs = [(FIG3_FOCAL_LENGTH, n) for n in FIG3_F_NUMBERS] + [(f, FIG3_F_NUMBER) for f in FIG3_FOCAL_LENGTHS]
    return {(f, n): blur_sensitivity(depths, f, n, focus_distance) for f, n in pairs}


def _label(focal_length: float, f_number: float) -> str:
    return f"f={focal_length * 1e3:g}mm N={f_number:g}"


def plot_blur_sensitivity(out_dir: str | Path, focus_distance: float = 0.5,
                          depths: np.ndarray | None = None) -> tuple[Path, Path]:
    """Write Fig. 3 as ``blur_sensitivity.png`` and its curves as ``blur_sensitivity.csv``.

    Args:
        out_dir: output directory (created if needed).
        focus_distance: Z_f, metres.
        depths: object distances Z, metres (default 0.5 to 3 m in 1 cm steps).

    Returns:
        The paths of the PNG and the CSV.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    depths = np.round(np.arange(0.5, 3.0 + 1e-9, 0.01), 2) if depths is None else np.asarray(depths, float)
    if not focus_distance > max(FIG3_FOCAL_LENGTHS):
        raise OptisimError(f"the focus distance must exceed the longest focal length "
                           f"({max(FIG3_FOCAL_LENGTHS):g} m), got {focus_distance:g} m")
    curves = blur_sensitivity_curves(depths, focus_distance)
    out_dir = Path(out_dir)
    ensure_writable_dir(out_dir)

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 7.2), sharex=True)
    colours = plt.cm.viridis(np.linspace(0, 0.9, max(len(FIG3_F_NUMBERS), len(FIG3_FOCAL_LENGTHS))))
    for colour, n in zip(colours, FIG3_F_NUMBERS):
        top.plot(depths, curves[(FIG3_FOCAL_LENGTH, n)] * 1e6, color=colour, label=f"N = {n:g}")
    for colour, f in zip(colours, FIG3_FOCAL_LENGTHS):
        bottom.plot(depths, curves[(f, FIG3_F_NUMBER)] * 1e6, color=colour, label=f"f = {f * 1e3:g} mm")
    top.set_title(f"f = {FIG3_FOCAL_LENGTH * 1e3:g} mm, varying N", fontsize=10)
    bottom.set_title(f"N = {FIG3_F_NUMBER:g}, varying f", fontsize=10)
    for ax in (top, bottom):
        ax.set_yscale("log")
        ax.set_ylabel(r"$ds/dZ$ ($\mu$m of blur per m)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    bottom.set_xlabel("object distance Z (m)")
    fig.suptitle(f"Blur sensitivity, Eq. 7, focused at $Z_f$ = {focus_distance:g} m", fontsize=11)
    fig.tight_layout()
    png, table = out_dir / "blur_sensitivity.png", out_dir / "blur_sensitivity.csv"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=150)
    plt.close(fig)

    with atomic_path(table) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["Z [m]"] + [f"ds/dZ [um/m] {_label(f, n)}" for f, n in curves])
        for i, z in enumerate(depths):
            writer.writerow([f"{z:.4f}"] + [f"{curves[key][i] * 1e6:.6g}" for key in curves])
    return png, table
