"""Where a trained network's far pixels go wrong: the error at depths beyond ``--beyond``
(1.75 m), split by distance to the nearest depth edge (0-4, 4-16, 16+ px) and by the
local share of pixels with events (quartiles, 15 x 15 px), for each dataset given.

A far surface seen beside a near silhouette that the network reads too near shows as a
bias in the 0-4 px band; one the dots are too sparse on, in the lowest quartile of lit
share. Run it on a rendered set and on a composed one: where the bands agree and their
shares differ, the gap between the sets is their layouts, not their image formation.

    .venv/bin/python benchmarks/far_edges.py RUN DATA [DATA ...] [--beyond 1.75]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.ndimage import uniform_filter

from optisim.factory.dataset import EventDepthDataset
from optisim.train.checkpoint import load_trained_model
from optisim.train.metrics import edge_distance

BANDS = ((0, 4), (4, 16), (16, None))
LIT_WINDOW = 15  # px: a few dot spacings at 320 x 180


def far_pixels(model, dataset: EventDepthDataset, beyond: float) -> np.ndarray:
    """(n, 4): true depth, predicted depth, edge distance and lit share of each valid
    pixel deeper than ``beyond``."""
    rows = []
    with torch.no_grad():
        for i in range(len(dataset)):
            sample = dataset[i]
            frame = sample["event_frame"]
            pred = model(frame[None]).float().numpy()[0, 0]
            depth = sample["depth"].numpy()[0]
            valid = sample["valid"].numpy()[0].astype(bool) & (depth > 0)
            edges = edge_distance(depth, valid)
            lit = uniform_filter((frame.numpy().sum(0) > 0).astype(np.float64), LIT_WINDOW)
            far = valid & (depth > beyond)
            rows.append(np.stack([depth[far], pred[far], edges[far], lit[far]], axis=1))
    return np.concatenate(rows)


def report(name: str, pixels: np.ndarray) -> None:
    depth, pred, edges, lit = pixels.T
    error = pred - depth

    def line(label: str, keep: np.ndarray) -> str:
        return (f"  {label}: {keep.mean():.2f} of the pixels, bias {100 * error[keep].mean():+.1f} cm, "
                f"L1 {100 * np.abs(error[keep]).mean():.1f} cm")

    print(f"{name}: {len(depth)} far pixels, bias {100 * error.mean():+.1f} cm, L1 {100 * np.abs(error).mean():.1f} cm")
    for lo, hi in BANDS:
        keep = (edges >= lo) & (edges < (np.inf if hi is None else hi))
        print(line(f"{lo}-{hi} px from an edge" if hi else f"{lo}+ px from an edge", keep))
    quartiles = np.quantile(lit, [0.0, 0.25, 0.5, 0.75, 1.0])
    for k, (lo, hi) in enumerate(zip(quartiles[:-1], quartiles[1:])):
        keep = (lit >= lo) & ((lit < hi) if k < 3 else (lit <= hi))
        print(line(f"lit share {lo:.2f}-{hi:.2f}", keep))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a training run directory")
    parser.add_argument("data", nargs="+", help="built datasets")
    parser.add_argument("--beyond", type=float, default=1.75, help="far means deeper than this, metres")
    args = parser.parse_args()
    model, _, _ = load_trained_model(args.run, torch.device("cpu"))
    for data in args.data:
        report(data, far_pixels(model, EventDepthDataset(data), args.beyond))


if __name__ == "__main__":
    main()
