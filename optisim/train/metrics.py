"""Depth-error metrics, as the paper reports them (L1 and % error against distance).

All metrics are over *valid* pixels with a positive ground truth. They are computed from
additive sums (:class:`ErrorSums`), so a whole evaluation set, a distance bin or one
object distance are all the same arithmetic, batch by batch.

============================  =============================================================
metric                        definition (p prediction, g ground truth, n valid pixels)
============================  =============================================================
``l1_m``                      mean |p - g|, metres
``relative_error_pct``        100 * sum |p - g| / sum g: the L1 as a percentage of the
                              mean true depth (at one object distance: of that distance)
``bias_m``                    mean (p - g), metres: positive when the network overestimates
``rmse_m``                    sqrt(mean (p - g)^2), metres
``abs_rel``                   mean |p - g| / g
``delta_1_25``                share of pixels with max(p / g, g / p) < 1.25
============================  =============================================================

Example:
    >>> import numpy as np
    >>> m = depth_errors(np.array([1.0, 2.0]), np.array([1.0, 1.5]), np.array([True, True]))
    >>> m["l1_m"], m["rmse_m"]
    (0.25, 0.3535533905932738)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

#: Width of the ground-truth depth bins, metres.
BIN_WIDTH = 0.25

#: Lower ends of the bands of distance to the nearest depth edge, pixels; the last band
#: is open. Depth between a projector's dots is unobserved, so near an edge which side a
#: pixel lies on is uncertain by about a dot spacing: a scene's error depends on how many
#: of its pixels lie near edges as much as on how well each is read.
EDGE_BANDS_PX = (0, 2, 4, 8, 16, 32)

#: A depth edge: neighbours whose depths differ by more than this fraction of the nearer.
EDGE_JUMP = 0.1


@dataclasses.dataclass(frozen=True)
class ErrorSums:
    """Sufficient statistics of depth errors over a set of pixels; they add with ``+``."""

    pixels: int = 0
    """Number of pixels."""
    abs_error: float = 0.0
    """sum |p - g|."""
    signed_error: float = 0.0
    """sum (p - g)."""
    squared_error: float = 0.0
    """sum (p - g)^2."""
    relative_error: float = 0.0
    """sum |p - g| / g."""
    depth: float = 0.0
    """sum g."""
    within_1_25: int = 0
    """Number of pixels with max(p / g, g / p) < 1.25."""

    @classmethod
    def of(cls, pred: np.ndarray, gt: np.ndarray) -> ErrorSums:
        """The sums over paired 1-D arrays of predicted and true depths (g > 0)."""
        p, g = np.asarray(pred, np.float64).ravel(), np.asarray(gt, np.float64).ravel()
        err = np.abs(p - g)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.maximum(p / g, g / p)
        return cls(pixels=int(p.size), abs_error=float(err.sum()), signed_error=float((p - g).sum()),
                   squared_error=float((err * err).sum()),
                   relative_error=float((err / g).sum()), depth=float(g.sum()),
                   within_1_25=int((ratio < 1.25).sum()))

    def __add__(self, other: ErrorSums) -> ErrorSums:
        return ErrorSums(*(getattr(self, f.name) + getattr(other, f.name) for f in dataclasses.fields(self)))

    def summary(self) -> dict[str, Any]:
        """The metrics of the module docstring (None for each when there are no pixels)."""
        n = self.pixels
        if n == 0:
            return {"pixels": 0, "l1_m": None, "relative_error_pct": None, "bias_m": None, "rmse_m": None,
                    "abs_rel": None, "delta_1_25": None}
        return {
            "pixels": n,
            "l1_m": self.abs_error / n,
            "relative_error_pct": 100.0 * self.abs_error / self.depth,
            "bias_m": self.signed_error / n,
            "rmse_m": math.sqrt(self.squared_error / n),
            "abs_rel": self.relative_error / n,
            "delta_1_25": self.within_1_25 / n,
        }


def valid_pixels(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paired predictions and ground truths where ``valid`` and the ground truth is positive."""
    mask = np.asarray(valid, bool) & (np.asarray(gt) > 0)
    return np.asarray(pred)[mask], np.asarray(gt)[mask]


def depth_errors(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict[str, Any]:
    """All metrics over the valid pixels of same-shaped prediction and ground-truth arrays."""
    return ErrorSums.of(*valid_pixels(pred, gt, valid)).summary()


def binned_sums(pred: np.ndarray, gt: np.ndarray, bin_width: float = BIN_WIDTH) -> dict[int, ErrorSums]:
    """:class:`ErrorSums` per ground-truth depth bin ``k`` = [k w, (k + 1) w) of paired 1-D arrays."""
    p, g = np.asarray(pred, np.float64).ravel(), np.asarray(gt, np.float64).ravel()
    bins = np.floor(g / bin_width).astype(np.int64)
    return {int(k): ErrorSums.of(p[bins == k], g[bins == k]) for k in np.unique(bins)}


def depth_edges(gt: np.ndarray, valid: np.ndarray, jump: float = EDGE_JUMP) -> np.ndarray:
    """(H, W) bool: the pixels on either side of a depth edge, between 4-neighbours whose
    depths differ by more than ``jump`` of the nearer one, or where a return meets no
    return (a silhouette before a blank background)."""
    g = np.where(np.asarray(valid, bool) & (np.asarray(gt) > 0), np.asarray(gt, np.float64), 0.0)
    edges = np.zeros(g.shape, bool)
    for axis in (0, 1):
        a, b = np.moveaxis(g, axis, 0)[:-1], np.moveaxis(g, axis, 0)[1:]
        lit_a, lit_b = a > 0, b > 0
        step = (lit_a != lit_b) | (lit_a & lit_b & (np.abs(a - b) > jump * np.minimum(a, b)))
        view = np.moveaxis(edges, axis, 0)
        view[:-1] |= step
        view[1:] |= step
    return edges


def edge_distance(gt: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) Euclidean distance, pixels, of every pixel to the nearest :func:`depth_edges`
    pixel (inf everywhere in a frame without an edge)."""
    from scipy.ndimage import distance_transform_edt

    edges = depth_edges(gt, valid)
    return distance_transform_edt(~edges) if edges.any() else np.full(edges.shape, np.inf)


def edge_band_sums(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict[int, ErrorSums]:
    """:class:`ErrorSums` per band of :data:`EDGE_BANDS_PX` (by index) of one (H, W) frame:
    each valid pixel by its Euclidean distance to the nearest depth edge pixel (an edge
    pixel is at 0; a frame without an edge puts all its pixels in the last band)."""
    distance = edge_distance(gt, valid)
    mask = np.asarray(valid, bool) & (np.asarray(gt) > 0)
    band = np.searchsorted(np.asarray(EDGE_BANDS_PX, np.float64), distance[mask], side="right") - 1
    p, g = np.asarray(pred)[mask], np.asarray(gt)[mask]
    return {int(k): ErrorSums.of(p[band == k], g[band == k]) for k in np.unique(band)}


def edge_table(sums: dict[int, ErrorSums]) -> list[dict[str, Any]]:
    """Rows ``{"edge_distance_lo_px", "edge_distance_hi_px" (None: open), "share", **metrics}``
    of every band, nearest the edges first; ``share`` is the band's fraction of the pixels."""
    total = sum(s.pixels for s in sums.values()) or 1
    highs = (*EDGE_BANDS_PX[1:], None)
    return [{"edge_distance_lo_px": lo, "edge_distance_hi_px": hi,
             "share": sums.get(k, ErrorSums()).pixels / total, **sums.get(k, ErrorSums()).summary()}
            for k, (lo, hi) in enumerate(zip(EDGE_BANDS_PX, highs))]


def add_into(table: dict[Any, ErrorSums], key: Any, sums: ErrorSums) -> None:
    """Accumulate ``sums`` under ``key``."""
    table[key] = table.get(key, ErrorSums()) + sums


def binned_errors(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray,
                  bin_width: float = BIN_WIDTH) -> list[dict[str, Any]]:
    """Metrics per ground-truth depth bin, non-empty bins only, nearest first."""
    return bin_table(binned_sums(*valid_pixels(pred, gt, valid), bin_width), bin_width)


def bin_table(sums: dict[int, ErrorSums], bin_width: float = BIN_WIDTH) -> list[dict[str, Any]]:
    """Rows ``{"depth_lo_m", "depth_hi_m", **metrics}`` of binned sums, nearest first."""
    return [{"depth_lo_m": round(k * bin_width, 9), "depth_hi_m": round((k + 1) * bin_width, 9), **sums[k].summary()}
            for k in sorted(sums)]
