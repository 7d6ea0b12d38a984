"""``optisim dataset compare``: the statistics mean what they say, and sets that cannot
be compared are refused in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.ndimage import shift as nd_shift

from conftest import assert_one_line_error
from optisim.factory.compare import dots, spectra, statistics
from optisim.factory.shard import ShardData, write_shard

H, W = 48, 64


def dot_frames(n: int, seed: int = 0) -> np.ndarray:
    """(n, H, W) whole counts: 3 x 3 dots of Poisson events on a regular grid."""
    rng = np.random.default_rng(seed)
    frames = np.zeros((n, H, W))
    for r in range(4, H - 4, 8):
        for c in range(4, W - 4, 8):
            frames[:, r - 1:r + 2, c - 1:c + 2] = rng.poisson(4.0, size=(n, 3, 3)) + 1
    return frames


def write_set(root, frames: np.ndarray, focus: float = 0.5, kind: str = "composed"):
    root.mkdir()
    n = len(frames)
    depth = np.full((n, H, W), 1.2, np.float32)
    data = ShardData(frames[:, None].astype(np.float32), depth, np.ones((n, H, W), np.uint8),
                     np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64), np.full(n, np.nan, np.float32))
    write_shard(root / "shard-00000.h5", data, {"kind": kind})
    recipe = {"rig": {"baseline": [0.05, 0.0, 0.0]}, "sequence": {"window": 0.05}, "warmup": 0.02}
    (root / "manifest.json").write_text(json.dumps({
        "format": "optisim-dataset/1", "name": root.name, "kind": kind, "aperture_sha256": "x",
        "focus_distance": focus, "representation": "count", "camera": {"sensor": [W, H]}, "recipe": recipe,
        "shards": [{"file": "shard-00000.h5", "samples": n}]}))
    return root


def test_dots_are_counted_whole_with_their_centres():
    frame = dot_frames(1)[0]
    counts, centres = dots(frame)
    assert len(counts) == 5 * 7
    assert counts.sum() == frame.sum()
    assert np.allclose(centres[0], [4, 4], atol=0.6)


def test_resampling_shows_as_lost_power_near_nyquist():
    """Half-pixel bilinear shifts (what composition once did) smooth the counts: the top
    fifth of the band loses most of its power, and counts stop being whole."""
    frames = np.random.default_rng(1).poisson(1.0, size=(8, H, W)).astype(float)
    smoothed = np.stack([nd_shift(f, (0, 0.5), order=1, mode="nearest") for f in frames])
    valid = np.ones(frames.shape, bool)
    depth = np.full(frames.shape, 1.0)
    sharp, smooth = statistics(frames, depth, valid), statistics(smoothed, depth, valid)
    assert smooth["nyquist_power_x"] < 0.5 * sharp["nyquist_power_x"]
    assert smooth["nyquist_power_y"] == pytest.approx(sharp["nyquist_power_y"], rel=0.2)  # shifted along x only
    assert sharp["whole_counts"] == 1.0 and smooth["whole_counts"] < 0.9
    along_x, _ = spectra(frames)
    assert along_x[1:].std() / along_x[1:].mean() < 0.2  # white (Poisson) noise: a flat spectrum


def test_compare_writes_json_and_figure_with_the_ratios(tmp_path, cli):
    a = write_set(tmp_path / "a", dot_frames(4, seed=0))
    b = write_set(tmp_path / "b", 2 * dot_frames(4, seed=0), kind="rendered")
    result = cli("dataset", "compare", a, b, "--out", tmp_path / "cmp")
    assert result.code == 0, result.err
    out = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 1000
    assert out["ratios_a_over_b"]["events_per_lit_pixel"] == pytest.approx(0.5)
    assert out["ratios_a_over_b"]["events_per_dot"] == pytest.approx(0.5)
    assert out["a"]["valid_without_events"] == pytest.approx(1 - 35 * 9 / (H * W))
    row = next(r for r in out["by_depth"] if r["depth_lo_m"] == 1.0)
    assert row["total_variation"] == pytest.approx(0.0, abs=1e-9)  # the same dots, twice the events
    assert row["events_per_dot_median_ratio"] == pytest.approx(0.5)
    assert "events per dot by the dot's depth (median, a / b): 1-1.5 m" in result.out


def test_sets_of_other_optics_are_refused_in_one_line(tmp_path, cli):
    a = write_set(tmp_path / "a", dot_frames(2))
    b = write_set(tmp_path / "b", dot_frames(2), focus=0.25)
    result = cli("dataset", "compare", a, b, "--out", tmp_path / "cmp")
    assert result.code == 2
    assert_one_line_error(result, "not comparable", "focus_distance")
    assert not (tmp_path / "cmp").exists()
    assert_one_line_error(cli("dataset", "compare", a, tmp_path / "nope", "--out", tmp_path / "cmp"), "nope")


def test_compare_replaces_only_its_own_output(tmp_path, cli):
    a = write_set(tmp_path / "a", dot_frames(2))
    out = tmp_path / "cmp"
    assert cli("dataset", "compare", a, a, "--out", out).code == 0
    assert_one_line_error(cli("dataset", "compare", a, a, "--out", out), "--overwrite")
    assert cli("dataset", "compare", a, a, "--out", out, "--overwrite").code == 0
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert cli("dataset", "compare", a, a, "--out", other, "--overwrite").code != 0
    assert (other / "notes.txt").read_text() == "mine" and not (other / "compare.json").exists()


def test_dots_compare_by_the_depth_of_their_centre():
    """Far dots blur into bigger groups: a set with far dots added has a larger median
    dot overall, and the same one among the dots at the depth both sets share."""
    near = dot_frames(4, seed=0)
    far = 10 * dot_frames(4, seed=1)
    frames = np.concatenate([near, far])
    depth = np.concatenate([np.full(near.shape, 1.2), np.full(far.shape, 2.5)])
    valid = np.ones(frames.shape, bool)
    alone, mixed = statistics(near, np.full(near.shape, 1.2), valid[:4]), statistics(frames, depth, valid)
    assert mixed["events_per_dot"]["median"] > 2 * alone["events_per_dot"]["median"]
    row = lambda s, lo: next(r for r in s["by_depth"] if r["depth_lo_m"] == lo)
    assert row(mixed, 1.0)["events_per_dot_median"] == row(alone, 1.0)["events_per_dot_median"]
    assert row(mixed, 1.0)["dots_with_centre_here"] == row(alone, 1.0)["dots_with_centre_here"] == 4 * 35
    assert row(mixed, 2.0)["dots_with_centre_here"] == 4 * 35 and row(alone, 2.0)["events_per_dot_median"] is None
    assert row(mixed, 2.0)["events_per_dot_median"] > 5 * row(alone, 1.0)["events_per_dot_median"]
