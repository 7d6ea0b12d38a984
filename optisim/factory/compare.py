"""Compare two built datasets of one scene family: do both image formations agree?

For example a composed set and a rendered set of the same walls and occluders. The
statistics are those a network could tell two simulators apart by:

- events per lit pixel (pixels with at least one event), overall and per depth bin;
- per-dot event counts: the events of each connected group of lit pixels (a dot's
  blurred image, or several dots where their blurs touch; single noise events are not
  dots), overall and per depth bin of the dot's centre (far dots blur into bigger
  groups, so sets of different depth mixtures compare per bin, not overall);
- the fraction of valid-depth pixels with no events (shadows, dark texture, slow motion);
- whether counts are whole numbers, and the pixel variance of the counts where lit;
- power spectra of the frames along x and y (resampling removes power near Nyquist);
- the PSF each path implies: the mean event-count patch around the dots' centres, per
  depth bin, compared between the sets by total variation.

Two sets are comparable when they share camera, aperture, focus, representation, rig
and window; otherwise :func:`compare_datasets` refuses in one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from ..errors import OptisimError
from ..io import atomic_dir, atomic_path, check_output_folder, read_json, write_json
from .shard import read_shard

DEPTH_BINS = (0.5, 1.0, 1.5, 2.0, 3.0)
"""Edges, metres, of the depth bins the per-depth statistics are reported in."""
PATCH = 25
"""Side, pixels, of the patch the implied PSF is averaged over (odd; the small camera's
largest blur is 13 px)."""
MIN_DOT_PIXELS = 4
"""Fewest lit pixels of a connected group counted as a dot: single noise events (leak,
shot noise) are not dots."""
DOT_HISTOGRAM_BINS = np.geomspace(1, 10_000, 41)
"""Edges of the events-per-dot histogram (log-spaced: dots near focus fire a few events,
far ones hundreds)."""
MATCHED = ("aperture_sha256", "focus_distance", "representation")
"""Manifest fields two comparable datasets must share (besides camera, rig, window)."""


def comparable(a: dict, b: dict) -> list[str]:
    """The reasons two manifests are not comparable (empty if they are)."""
    problems = [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in MATCHED if a.get(k) != b.get(k)]
    if a.get("camera") != b.get("camera"):
        problems.append("camera differs")
    for key in ("rig", "sequence", "warmup"):
        if a.get("recipe", {}).get(key) != b.get("recipe", {}).get(key):
            problems.append(f"recipe {key} differs")
    return problems


def read_samples(path: Path, limit: int) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
    """Manifest and the first ``limit`` samples' (N, H, W) event counts, depth and valid mask."""
    meta = read_json(path / "manifest.json")
    if meta.get("format") != "optisim-dataset/1":
        raise OptisimError(f"{path}: manifest.json is not an optisim dataset manifest")
    frames, depths, valids = [], [], []
    for entry in meta["shards"]:
        data, _ = read_shard(path / entry["file"])
        frames.extend(data.event_frame.sum(axis=1)), depths.extend(data.depth), valids.extend(data.valid.astype(bool))
        if len(frames) >= limit:
            break
    if not frames:
        raise OptisimError(f"{path}: has no samples")
    return meta, np.stack(frames[:limit]), np.stack(depths[:limit]), np.stack(valids[:limit])


def spectra(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean power spectra along x and along y of the mean-removed frames, normalised by
    the frames' mean count squared (so a denser set is not 'more powerful')."""
    x = frames - frames.mean(axis=(1, 2), keepdims=True)
    norm = max(float(frames.mean()) ** 2, 1e-12)
    along_x = (np.abs(np.fft.rfft(x, axis=2)) ** 2).mean(axis=(0, 1)) / x.shape[2] / norm
    along_y = (np.abs(np.fft.rfft(x, axis=1)) ** 2).mean(axis=(0, 2)) / x.shape[1] / norm
    return along_x, along_y


def dots(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Events and (row, col) event-weighted centres of each dot: a connected group of at
    least :data:`MIN_DOT_PIXELS` lit pixels."""
    labels, n = ndimage.label(frame > 0)
    if n == 0:
        return np.zeros(0), np.zeros((0, 2))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    index = np.flatnonzero(sizes >= MIN_DOT_PIXELS)
    index = index[index > 0]
    if index.size == 0:
        return np.zeros(0), np.zeros((0, 2))
    counts = np.asarray(ndimage.sum(frame, labels, index))
    centres = np.asarray(ndimage.center_of_mass(frame, labels, index))
    return counts, centres


def implied_psf(frame: np.ndarray, depth: np.ndarray, valid: np.ndarray, centres: np.ndarray, lo: float,
                hi: float) -> tuple[np.ndarray, int]:
    """Sum of the PATCH x PATCH event patches around the dots whose centre has valid depth
    in [lo, hi) with the whole patch inside the frame; and how many."""
    half = PATCH // 2
    h, w = frame.shape
    total, used = np.zeros((PATCH, PATCH)), 0
    for r, c in np.rint(centres).astype(int):
        if half <= r < h - half and half <= c < w - half and valid[r, c] and lo <= depth[r, c] < hi:
            total += frame[r - half:r + half + 1, c - half:c + half + 1]
            used += 1
    return total, used


def statistics(frames: np.ndarray, depth: np.ndarray, valid: np.ndarray) -> dict[str, Any]:
    """Every statistic of one set (see the module docstring)."""
    lit = frames > 0
    good = valid & (depth > 0)
    per_dot, dot_depth, psfs = [], [], {k: [np.zeros((PATCH, PATCH)), 0] for k in range(len(DEPTH_BINS) - 1)}
    for f, z, v in zip(frames, depth, good):
        counts, centres = dots(f)
        per_dot.append(counts)
        r, c = np.rint(centres).astype(int).T if len(centres) else (np.zeros(0, int), np.zeros(0, int))
        dot_depth.append(np.where(v[r, c], z[r, c], np.nan))
        for k in psfs:
            total, used = implied_psf(f, z, v, centres, DEPTH_BINS[k], DEPTH_BINS[k + 1])
            psfs[k][0] += total
            psfs[k][1] += used
    per_dot, dot_depth = np.concatenate(per_dot), np.concatenate(dot_depth)
    along_x, along_y = spectra(frames.astype(np.float64))
    bins = []
    for k in range(len(DEPTH_BINS) - 1):
        lo, hi = DEPTH_BINS[k], DEPTH_BINS[k + 1]
        sel = good & (depth >= lo) & (depth < hi)
        total, used = psfs[k]
        in_bin = per_dot[(dot_depth >= lo) & (dot_depth < hi)]
        bins.append({
            "depth_lo_m": lo, "depth_hi_m": hi, "valid_pixels": int(sel.sum()),
            "events_per_lit_pixel": float(frames[sel & lit].mean()) if (sel & lit).any() else None,
            "valid_without_events": float((sel & ~lit).sum() / sel.sum()) if sel.any() else None,
            "events_per_dot_median": float(np.median(in_bin)) if in_bin.size else None,
            "dots_with_centre_here": int(in_bin.size),
            "dots": used,
            "psf": (total / total.sum()).tolist() if used else None,
        })
    values = frames[lit]
    return {
        "samples": int(len(frames)),
        "events_per_lit_pixel": float(values.mean()) if values.size else 0.0,
        "lit_pixel_variance": float(values.var()) if values.size else 0.0,
        "whole_counts": float(np.mean(values == np.rint(values))) if values.size else 1.0,
        "valid_without_events": float((good & ~lit).sum() / max(int(good.sum()), 1)),
        "events_per_dot": {"mean": float(per_dot.mean()) if per_dot.size else 0.0,
                           "median": float(np.median(per_dot)) if per_dot.size else 0.0,
                           "dots": int(per_dot.size)},
        "events_per_dot_histogram": np.histogram(per_dot, bins=DOT_HISTOGRAM_BINS)[0].tolist(),
        "power_x": along_x.tolist(),
        "power_y": along_y.tolist(),
        # power in the top fifth of the band relative to the whole: what resampling smooths away
        "nyquist_power_x": float(along_x[int(0.8 * len(along_x)):].sum() / max(along_x[1:].sum(), 1e-12)),
        "nyquist_power_y": float(along_y[int(0.8 * len(along_y)):].sum() / max(along_y[1:].sum(), 1e-12)),
        "by_depth": bins,
    }


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def compare_datasets(a: str | Path, b: str | Path, out: str | Path, limit: int = 64,
                     overwrite: bool = False) -> dict[str, Any]:
    """Write ``compare.json`` and ``compare.png`` into the folder ``out`` (written whole;
    an existing one only replaced with ``overwrite`` if optisim wrote it); returns the
    json's contents."""
    a, b, out = Path(a), Path(b), Path(out)
    check_output_folder(out, overwrite=overwrite)
    for path in (a, b):
        if not (path / "manifest.json").is_file():
            raise OptisimError(f"{path}: not a dataset directory (no manifest.json)")
    meta_a, meta_b = read_json(a / "manifest.json"), read_json(b / "manifest.json")
    problems = comparable(meta_a, meta_b)
    if problems:
        raise OptisimError(f"{a} and {b} are not comparable: {'; '.join(problems)}")
    if limit < 1:
        raise OptisimError("--samples: must be at least 1")
    sets = {}
    for name, path in (("a", a), ("b", b)):
        meta, frames, depth, valid = read_samples(path, limit)
        sets[name] = {"path": str(path), "name": meta["name"], "kind": meta["kind"], **statistics(frames, depth, valid)}
    sa, sb = sets["a"], sets["b"]
    psf_tv = []
    for ba, bb in zip(sa["by_depth"], sb["by_depth"]):
        tv = None
        if ba["psf"] is not None and bb["psf"] is not None:
            tv = 0.5 * float(np.abs(np.asarray(ba["psf"]) - np.asarray(bb["psf"])).sum())
        psf_tv.append({"depth_lo_m": ba["depth_lo_m"], "depth_hi_m": ba["depth_hi_m"], "total_variation": tv,
                       "events_per_lit_pixel_ratio": ratio(ba["events_per_lit_pixel"], bb["events_per_lit_pixel"]),
                       "events_per_dot_median_ratio": ratio(ba["events_per_dot_median"], bb["events_per_dot_median"])})
    result = {
        "format": "optisim-compare/1",
        "a": sa, "b": sb,
        "ratios_a_over_b": {k: ratio(sa[k], sb[k]) for k in
                            ("events_per_lit_pixel", "lit_pixel_variance", "valid_without_events",
                             "nyquist_power_x", "nyquist_power_y")}
        | {"events_per_dot": ratio(sa["events_per_dot"]["mean"], sb["events_per_dot"]["mean"])},
        "by_depth": psf_tv,
    }
    with atomic_dir(out, overwrite=overwrite) as tmp:
        write_json(tmp / "compare.json", result)
        plot_comparison(result, tmp / "compare.png")
    return result


def plot_comparison(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sa, sb = result["a"], result["b"]
    bins = [k for k, row in enumerate(result["by_depth"]) if sa["by_depth"][k]["psf"] and sb["by_depth"][k]["psf"]]
    fig, axes = plt.subplots(2, max(3, len(bins)), figsize=(3.2 * max(3, len(bins)), 6.4), squeeze=False)
    labels = [f"{s['name']} ({s['kind']})" for s in (sa, sb)]
    for s, label in zip((sa, sb), labels):
        f = np.linspace(0, 0.5, len(s["power_x"]))
        axes[0, 0].semilogy(f[1:], s["power_x"][1:], label=label)
        axes[0, 1].semilogy(np.linspace(0, 0.5, len(s["power_y"]))[1:], s["power_y"][1:], label=label)
        hist = np.asarray(s["events_per_dot_histogram"], float)
        axes[0, 2].step(DOT_HISTOGRAM_BINS[:-1], hist / max(hist.sum(), 1), where="post", label=label)
    axes[0, 2].set_xscale("log")
    axes[0, 0].set(title="power along x", xlabel="cycles / pixel")
    axes[0, 1].set(title="power along y", xlabel="cycles / pixel")
    axes[0, 2].set(title="events per dot", xlabel="events", ylabel="fraction of dots")
    axes[0, 0].legend(fontsize=7)
    for ax in axes[0, 3:]:
        ax.axis("off")
    for j in range(axes.shape[1]):
        axes[1, j].axis("off")
    for j, k in enumerate(bins):
        row = result["by_depth"][k]
        pair = np.concatenate([np.asarray(sa["by_depth"][k]["psf"]), np.asarray(sb["by_depth"][k]["psf"])], axis=1)
        axes[1, j].imshow(pair, cmap="magma")
        axes[1, j].set_title(f"{row['depth_lo_m']:g}-{row['depth_hi_m']:g} m: a | b\nTV {row['total_variation']:.2f}",
                             fontsize=8)
    fig.suptitle(f"a = {labels[0]}, b = {labels[1]}: implied PSFs (bottom)", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
