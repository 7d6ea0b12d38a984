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
