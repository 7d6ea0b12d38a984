"""Evaluating a trained run on a dataset the way the paper reports results.

:func:`evaluate` runs the network on whole frames and reports, over valid pixels, the
metrics of :mod:`optisim.train.metrics` overall, per 0.25 m bin of ground-truth depth,
per band of distance to the nearest depth edge, and per benchmark object distance when the samples have one (over all valid pixels of
those samples: in the box benchmark, the box before a blank background), each beside the
L1 of the mean-depth baseline (predicting the training set's mean valid depth everywhere).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..errors import OptisimError
from ..factory.dataset import EventDepthDataset, manifest_sha256, read_manifest, trained_range
from ..io import ensure_writable_dir, sha256_file, write_json
from ..progress import progress as progress_bar
from .checkpoint import CHECKPOINT, load_trained_model
from .loop import resolve_device
from .metrics import (BIN_WIDTH, ErrorSums, add_into, bin_table, binned_sums, edge_band_sums, edge_table,
                      valid_pixels)
from .plots import plot_error_vs_distance, plot_samples

METRICS_FORMAT = "optisim-metrics/1"

#: The figures ``plots`` draws beside ``metrics.json``: error against distance, and samples.
FIGURES = ("error_vs_distance.png", "samples.png")


def training_range(record: dict[str, Any]) -> tuple[float, float] | None:
    """The depths the run's training layouts span, from its training set's manifest
    (None if that set is not composed or no longer readable)."""
    try:
        return trained_range(read_manifest(record["train_data"]["path"]))
    except (OptisimError, KeyError):
        return None


def evaluate(run_dir: str | Path, data_dir: str | Path, out_dir: str | Path | None = None, *,
             device: str | None = None, batch_size: int = 4, plot_samples_count: int = 4,
             plots: bool = True, progress: bool = True) -> dict[str, Any]:
    """Metrics of the run's network on every sample of ``data_dir``.

    Args:
        run_dir: a training run (see :mod:`optisim.train.checkpoint`).
        data_dir: a built dataset; whole frames are evaluated, unaugmented.
        out_dir: if given, receives ``metrics.json`` and, with ``plots``,
            ``error_vs_distance.png`` and ``samples.png``.
        device: ``"cpu"``, ``"cuda"`` or None for CUDA when available.
        batch_size: frames per forward pass.
        plot_samples_count: samples shown in ``samples.png``.
        plots: draw the figures into ``out_dir``.
        progress: show a progress bar.

    Returns:
        The contents of ``metrics.json``: top-level ``l1_m``, ``relative_error_pct``
        (100 sum |error| / sum depth), ``l1_pct_of_range`` (the paper's % error: L1 over
        ``depth_range_m``, the farthest benchmark object or depth bin),
        ``rmse_m``, ``abs_rel``, ``delta_1_25``, ``pixels``, ``baseline_l1_m``, lists
        ``by_depth``, ``by_edge_distance`` (with each band's ``share`` of the pixels) and
        ``by_object_distance`` of the same per bin, band or distance, and
        ``by_sample_l1_m``, each sample's mean error in dataset order (None for a sample
        without a valid pixel), for paired comparisons of runs.
    """
    dev = resolve_device(device)
    model, config, record = load_trained_model(run_dir, dev)
    dataset = EventDepthDataset(data_dir)
    if dataset.frame_shape[0] != config.model.in_channels:
        raise OptisimError(f"{data_dir}: event frames have {dataset.frame_shape[0]} channels, "
                           f"the run's model takes {config.model.in_channels}")
    mean_depth = float(record["train_data"]["mean_depth_m"])
    span = training_range(record)
    inside, outside = ErrorSums(), ErrorSums()

    by_bin: dict[int, ErrorSums] = {}
    by_edge: dict[int, ErrorSums] = {}
    base_bin: dict[int, ErrorSums] = {}
    by_object: dict[float, ErrorSums] = {}
    base_object: dict[float, ErrorSums] = {}
    object_samples: dict[float, int] = {}
    shown: list[dict[str, np.ndarray]] = []
    by_sample: list[float | None] = []
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    with torch.no_grad():
        for batch in progress_bar(loader, total=len(loader), desc="evaluate", unit="batch", enabled=progress):
            pred = model(batch["event_frame"].to(dev)).float().cpu().numpy()[:, 0]
            depth, valid = batch["depth"].numpy()[:, 0], batch["valid"].numpy()[:, 0]
            for j in range(len(pred)):
                p, g = valid_pixels(pred[j], depth[j], valid[j])
                by_sample.append(float(np.abs(p - g).mean()) if g.size else None)
                for k, sums in binned_sums(p, g).items():
                    add_into(by_bin, k, sums)
                for k, sums in edge_band_sums(pred[j], depth[j], valid[j]).items():
                    add_into(by_edge, k, sums)
                if span is not None:
                    within = (g >= span[0]) & (g <= span[1])
                    inside, outside = inside + ErrorSums.of(p[within], g[within]), outside + ErrorSums.of(p[~within], g[~within])
                for k, sums in binned_sums(np.full(g.shape, mean_depth), g).items():
                    add_into(base_bin, k, sums)
                distance = float(batch["object_distance"][j])
                if math.isfinite(distance):
                    key = round(distance, 6)
                    add_into(by_object, key, ErrorSums.of(p, g))
                    add_into(base_object, key, ErrorSums.of(np.full(g.shape, mean_depth), g))
                    object_samples[key] = object_samples.get(key, 0) + 1
                if len(shown) < plot_samples_count:
                    shown.append({"event_frame": batch["event_frame"][j].sum(0).numpy(), "pred": pred[j],
                                  "depth": depth[j], "valid": valid[j] & (depth[j] > 0)})
    overall = sum(by_bin.values(), ErrorSums())
    if overall.pixels == 0:
        raise OptisimError(f"{data_dir}: no valid depth pixel to evaluate against")
    baseline = sum(base_bin.values(), ErrorSums())
    rows = bin_table(by_bin)
    for row, k in zip(rows, sorted(by_bin)):
        row["baseline_l1_m"] = base_bin[k].summary()["l1_m"]
    # the paper's "% error" is the L1 over the benchmark's depth range (7 cm / 2.5 m = 2.8 %)
    depth_range = max(by_object) if by_object else max(row["depth_hi_m"] for row in rows)
    summary = overall.summary()
    metrics: dict[str, Any] = {
        "format": METRICS_FORMAT,
        "run": str(Path(run_dir).resolve()),
        "data": str(dataset.root.resolve()),
        "manifest_sha256": manifest_sha256(dataset.root),
        "checkpoint_sha256": sha256_file(Path(run_dir) / CHECKPOINT),
        "aperture": dataset.manifest.get("aperture"),
        "focus_distance": dataset.manifest.get("focus_distance"),
        "samples": len(dataset),
        **summary,
        "baseline_l1_m": baseline.summary()["l1_m"],
        "depth_range_m": depth_range,
        "l1_pct_of_range": 100 * summary["l1_m"] / depth_range,
        "mean_train_depth_m": mean_depth,
        # ground truth inside and outside the depths the training layouts span
        "trained_range_m": list(span) if span is not None else None,
        "inside_trained_range": inside.summary() if inside.pixels else None,
        "outside_trained_range": outside.summary() if outside.pixels else None,
        "bin_width_m": BIN_WIDTH,
        "by_depth": rows,
        # distance to the nearest depth edge (metrics.EDGE_BANDS_PX): where the error lies
        "by_edge_distance": edge_table(by_edge),
        "by_object_distance": [
            {"object_distance_m": d, "samples": object_samples[d], **by_object[d].summary(),
             "baseline_l1_m": base_object[d].summary()["l1_m"]}
            for d in sorted(by_object)
        ],
        "by_sample_l1_m": by_sample,
    }
    if out_dir is not None:
        out = Path(out_dir)
        ensure_writable_dir(out)
        write_json(out / "metrics.json", metrics)
        if plots:
            plot_error_vs_distance(metrics, out / FIGURES[0])
            plot_samples(shown, out / FIGURES[1], (config.model.min_depth, config.model.max_depth))
    return metrics
