"""The figures of a training run and an evaluation (matplotlib, Agg, written atomically)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..io import atomic_path


def _save(fig: Figure, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")


def plot_loss_curve(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Training (and validation) L1 per epoch, log scale, from ``train_log.csv`` rows."""
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    epochs = [int(r["epoch"]) for r in rows]
    ax.plot(epochs, [float(r["train_l1_m"]) for r in rows], "o-", label="train")
    val = [(int(r["epoch"]), float(r["val_l1_m"])) for r in rows if r["val_l1_m"] not in ("", None)]
    if val:
        ax.plot(*zip(*val), "s-", label="validation")
    ax.set(xlabel="epoch", ylabel="L1 on valid pixels (m)", yscale="log", title="Training loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    _save(fig, path)


def plot_error_vs_distance(metrics: dict[str, Any], path: Path) -> None:
    """L1 (cm) and % error against object distance, the paper's Fig. 5 style, and L1 by
    distance to the nearest depth edge (each band's share of the pixels on its bar).

    Uses the per-object-distance rows when the samples have one, else the ground-truth
    depth bins (plotted at their centres). The dashed line is the mean-depth baseline.
    """
    rows = metrics["by_object_distance"]
    if rows:
        x = [r["object_distance_m"] for r in rows]
        xlabel = "object distance Z (m)"
    else:
        rows = metrics["by_depth"]
        x = [(r["depth_lo_m"] + r["depth_hi_m"]) / 2 for r in rows]
        xlabel = f"ground-truth depth, {metrics['bin_width_m']:g} m bins (m)"
    fig = Figure(figsize=(15, 4))
    ax_l1, ax_pct, ax_edge = fig.subplots(1, 3)
    ax_l1.plot(x, [100 * r["l1_m"] for r in rows], "o-", label="network")
    ax_l1.plot(x, [100 * r["baseline_l1_m"] for r in rows], "--", color="grey", label="mean-depth baseline")
    ax_l1.set(xlabel=xlabel, ylabel="$l_1$ error (cm)")
    ax_l1.legend()
    ax_pct.plot(x, [r["relative_error_pct"] for r in rows], "o-", color="C1")
    ax_pct.set(xlabel=xlabel, ylabel="error (% of depth)")
    bands = [r for r in metrics.get("by_edge_distance", []) if r["pixels"]]
    labels = [f"{r['edge_distance_lo_px']}-{r['edge_distance_hi_px']}" if r["edge_distance_hi_px"]
              else f"{r['edge_distance_lo_px']}+" for r in bands]
    bars = ax_edge.bar(labels, [100 * r["l1_m"] for r in bands], color="C2")
    ax_edge.bar_label(bars, [f"{100 * r['share']:.0f} %" for r in bands], fontsize=8)  # share of the pixels
    ax_edge.set(xlabel="distance to the nearest depth edge (px)", ylabel="$l_1$ error (cm)",
                title="share of the pixels on each bar")
    for ax in (ax_l1, ax_pct, ax_edge):
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0)
    where = ", ".join(f"{k} {metrics[k]}" for k in ("aperture", "focus_distance") if metrics.get(k) is not None)
    fig.suptitle(f"Depth error against distance ({where}): L1 {100 * metrics['l1_m']:.1f} cm, "
                 f"{metrics['relative_error_pct']:.2f} %")
    _save(fig, path)


def plot_samples(samples: Sequence[dict[str, np.ndarray]], path: Path, depth_range: tuple[float, float]) -> None:
    """Rows of input (log1p events) / prediction / ground truth / |error| for a few samples.

    Each sample is ``{"event_frame": (H, W), "pred": (H, W), "depth": (H, W), "valid": (H, W)}``.
    """
    fig = Figure(figsize=(16, 2.6 * len(samples) + 0.4))
    axes = np.atleast_2d(fig.subplots(len(samples), 4, squeeze=False))
    lo, hi = depth_range
    for row, s in zip(axes, samples):
        invalid = ~s["valid"]
        err = np.ma.array(np.abs(s["pred"] - s["depth"]), mask=invalid)
        panels = [
            (np.log1p(s["event_frame"]), "gray", None, None, "input log(1 + events)"),
            (s["pred"], "viridis", lo, hi, "prediction (m)"),
            (np.ma.array(s["depth"], mask=invalid), "viridis", lo, hi, "ground truth (m)"),
            (err, "magma", 0, None, f"|error| (m), mean {float(err.mean()) if err.count() else float('nan'):.3f}"),
        ]
        for ax, (image, cmap, vmin, vmax, title) in zip(row, panels):
            im = ax.imshow(image, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
            ax.set_title(title, fontsize=9)
            ax.set_axis_off()
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    _save(fig, path)
