"""Depth metrics on hand-built predictions, with the values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optisim.train.metrics import ErrorSums, binned_errors, binned_sums, depth_errors

# Four valid pixels (binary fractions, so every ratio below is exact), one invalid pixel
# with a wild prediction, and one "valid" pixel with no return (depth 0) to be ignored.
PRED = np.array([[1.0, 2.0, 1.0, 2.5], [9.0, 5.0, 0.0, 0.0]])
GT = np.array([[1.0, 1.5, 1.25, 2.0], [0.75, 0.0, 0.0, 0.0]])
VALID = np.array([[True, True, True, True], [False, True, False, False]])


def test_metrics_worked_by_hand():
    m = depth_errors(PRED, GT, VALID)
    # |errors| = 0, 0.5, 0.25, 0.5
    assert m["pixels"] == 4
    assert m["l1_m"] == pytest.approx(1.25 / 4)  # 0.3125 m
    # signed errors 0 + 0.5 - 0.25 + 0.5 = 0.75
    assert m["bias_m"] == pytest.approx(0.75 / 4)
    # squared errors 0 + 0.25 + 0.0625 + 0.25 = 0.5625; mean 0.140625; root 0.375
    assert m["rmse_m"] == pytest.approx(0.375)
    # |e| / g = 0, 1/3, 0.2, 0.25
    assert m["abs_rel"] == pytest.approx((1 / 3 + 0.2 + 0.25) / 4)
    # sum |e| / sum g = 1.25 / 5.75
    assert m["relative_error_pct"] == pytest.approx(100 * 1.25 / 5.75)
    # max(p/g, g/p) = 1, 4/3, 1.25, 1.25: only the first is strictly below 1.25
    assert m["delta_1_25"] == pytest.approx(0.25)


def test_depth_bins_worked_by_hand():
    rows = binned_errors(PRED, GT, VALID, bin_width=0.25)
    # ground truths 1.0, 1.5, 1.25, 2.0 fall in [1.0, 1.25), [1.5, 1.75), [1.25, 1.5), [2.0, 2.25)
    assert [(r["depth_lo_m"], r["depth_hi_m"]) for r in rows] == [(1.0, 1.25), (1.25, 1.5), (1.5, 1.75), (2.0, 2.25)]
    assert [r["pixels"] for r in rows] == [1, 1, 1, 1]
    assert [r["l1_m"] for r in rows] == pytest.approx([0.0, 0.25, 0.5, 0.5])
    assert [r["relative_error_pct"] for r in rows] == pytest.approx([0.0, 20.0, 100 / 3, 25.0])
    wide = binned_errors(PRED, GT, VALID, bin_width=1.0)  # [1, 2) holds three pixels, [2, 3) one
    assert [r["pixels"] for r in wide] == [3, 1]
    assert wide[0]["l1_m"] == pytest.approx(0.75 / 3)


def test_sums_add_up_to_the_whole():
    rng = np.random.default_rng(3)
    gt = rng.uniform(0.3, 3.0, 5000)
    pred = gt + rng.normal(0, 0.1, gt.size)
    parts = binned_sums(pred, gt, 0.25)
    total = sum(parts.values(), ErrorSums())
    whole = ErrorSums.of(pred, gt)
    assert total.pixels == whole.pixels == 5000
    for key, value in whole.summary().items():
        assert total.summary()[key] == pytest.approx(value, rel=1e-12)
    # and against the textbook formulas
    summary = whole.summary()
    assert summary["rmse_m"] == pytest.approx(math.sqrt(np.mean((pred - gt) ** 2)))
    assert summary["delta_1_25"] == pytest.approx(np.mean(np.maximum(pred / gt, gt / pred) < 1.25))


def test_no_pixels_gives_no_numbers():
    m = depth_errors(PRED, GT, np.zeros_like(VALID))
    assert m["pixels"] == 0 and m["l1_m"] is None and m["rmse_m"] is None
    assert binned_errors(PRED, GT, np.zeros_like(VALID)) == []


def test_depth_edges_are_jumps_and_silhouettes_not_slopes():
    from optisim.train.metrics import depth_edges

    step = np.ones((6, 10))
    step[:, 5:] = 2.0  # a jump of 100 % between columns 4 and 5
    assert np.array_equal(np.flatnonzero(depth_edges(step, np.ones_like(step)).any(0)), [4, 5])
    slope = np.tile(1.0 + 0.05 * np.arange(10), (6, 1))  # 5 % per pixel: a slanted plane
    assert not depth_edges(slope, np.ones_like(slope)).any()
    silhouette = np.ones((6, 10))
    silhouette[:, 7:] = 0.0  # no return beyond column 6
    assert np.array_equal(np.flatnonzero(depth_edges(silhouette, silhouette > 0).any(0)), [6, 7])


def test_edge_bands_hold_the_error_where_it_is_made():
    """An error made only on the two columns at a depth step lands in the first band,
    and the bands partition the valid pixels by their distance to the step."""
    from optisim.train.metrics import EDGE_BANDS_PX, edge_band_sums, edge_table

    gt = np.ones((8, 80))
    gt[:, 40:] = 2.0
    pred = gt.copy()
    pred[:, 38:42] += 0.5  # the step's pixels (columns 39, 40) and those 1 px from them
    table = edge_table(edge_band_sums(pred, gt, np.ones_like(gt)))
    assert [r["edge_distance_lo_px"] for r in table] == list(EDGE_BANDS_PX)
    assert table[0]["l1_m"] == pytest.approx(0.5) and all(r["l1_m"] == 0 for r in table[1:])
    # distance 0-1 px: 4 columns, 2-3: 4, 4-7: 8, 8-15: 16, 16-31: 32, 32 and more: 8 a side
    assert [r["pixels"] for r in table] == [8 * n for n in (4, 4, 8, 16, 32, 16)]
    assert sum(r["share"] for r in table) == pytest.approx(1.0)
