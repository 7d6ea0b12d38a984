"""Evaluation of a run: metrics over a dataset, per depth bin and object distance, and plots."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from optisim.factory.shard import read_shard
from optisim.train.checkpoint import load_trained_model
from optisim.train.evaluate import evaluate
from optisim.train.loop import train_model
from conftest import assert_one_line_error
from train_synthetic import one_thread, tiny_config, write_synthetic_dataset  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")

DISTANCES = [0.75, 1.25, 2.0]


@pytest.fixture(scope="module")
def run_and_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    torch.set_num_threads(1)
    run = train_model(tiny_config(epochs=1), write_synthetic_dataset(root / "train", samples=8, shards=1),
                      root / "run", progress=False)
    bench = write_synthetic_dataset(root / "bench", samples=6, shards=2, seed=4, object_distances=DISTANCES)
    return run, bench


def predictions(run, data):
    """The run's predictions on every sample, computed directly from the shards."""
    model, _, record = load_trained_model(run)
    out = []
    for k in range(2):
        shard, _ = read_shard(data / f"shard-0000{k}.h5")
        with torch.no_grad():
            pred = model(torch.from_numpy(shard.event_frame)).numpy()[:, 0]
        out += [(pred[i], shard.depth[i], shard.valid[i].astype(bool), float(shard.object_distance[i]))
                for i in range(len(shard))]
    return out, record["train_data"]["mean_depth_m"]


def test_metrics_match_a_direct_computation(run_and_data, tmp_path):
    run, bench = run_and_data
    m = evaluate(run, bench, tmp_path / "eval", progress=False)
    samples, mean_depth = predictions(run, bench)
    p = np.concatenate([s[0][s[2]] for s in samples]).astype(np.float64)
    g = np.concatenate([s[1][s[2]] for s in samples]).astype(np.float64)
    assert m["samples"] == 6 and m["pixels"] == g.size
    assert m["l1_m"] == pytest.approx(np.abs(p - g).mean(), rel=1e-5)
    assert m["rmse_m"] == pytest.approx(np.sqrt(((p - g) ** 2).mean()), rel=1e-5)
    assert m["baseline_l1_m"] == pytest.approx(np.abs(mean_depth - g).mean(), rel=1e-9)
    # the paper's "% error": L1 over the benchmark's range (its farthest object)
    assert m["depth_range_m"] == max(DISTANCES)
    assert m["l1_pct_of_range"] == pytest.approx(100 * m["l1_m"] / max(DISTANCES))
    assert m["mean_train_depth_m"] == mean_depth
    # the box stands at one distance per sample: per-distance rows hold exactly its pixels
    assert [r["object_distance_m"] for r in m["by_object_distance"]] == DISTANCES
    for row, distance in zip(m["by_object_distance"], DISTANCES):
        ours = [s for s in samples if s[3] == pytest.approx(distance)]
        err = np.concatenate([np.abs(s[0] - s[1])[s[2]] for s in ours])
        assert row["samples"] == len(ours) == 2
        assert row["l1_m"] == pytest.approx(err.mean(), rel=1e-5)
        assert row["baseline_l1_m"] == pytest.approx(abs(mean_depth - distance), rel=1e-6)
        assert row["relative_error_pct"] == pytest.approx(100 * err.mean() / distance, rel=1e-5)
    # depth bins partition the pixels; each box distance lands in its own 0.25 m bin
    assert sum(r["pixels"] for r in m["by_depth"]) == g.size
    assert [r["depth_lo_m"] for r in m["by_depth"]] == [0.75, 1.25, 2.0]
    # so do the bands of distance to a depth edge, and their errors add up to the whole
    assert sum(r["pixels"] for r in m["by_edge_distance"]) == g.size
    assert sum(r["pixels"] * (r["l1_m"] or 0) for r in m["by_edge_distance"]) == pytest.approx(
        np.abs(p - g).sum(), rel=1e-5)
    # what was returned is what was written
    assert json.loads((tmp_path / "eval" / "metrics.json").read_text()) == json.loads(json.dumps(m))
    for name in ("error_vs_distance.png", "samples.png"):
        assert (tmp_path / "eval" / name).read_bytes()[:4] == b"\x89PNG"
    # each sample's own error, in dataset order (paired comparisons of runs use it)
    assert m["by_sample_l1_m"] == pytest.approx([np.abs(s[0] - s[1])[s[2]].mean() for s in samples], rel=1e-5)


def test_without_plots_only_the_metrics_are_written(run_and_data, tmp_path):
    run, bench = run_and_data
    m = evaluate(run, bench, tmp_path / "eval", plots=False, progress=False)
    assert sorted(p.name for p in (tmp_path / "eval").iterdir()) == ["metrics.json"]
    assert m == evaluate(run, bench, None, progress=False)


def test_eval_verb_prints_the_table(run_and_data, tmp_path, cli):
    run, bench = run_and_data
    result = cli("eval", run, "--data", bench, "--out", tmp_path / "e", "--no-progress")
    assert result.code == 0, result.err
    lines = result.out.splitlines()
    assert lines[0].startswith("object distance")
    assert [float(line.split()[0]) for line in lines[1:4]] == DISTANCES
    assert lines[-2].startswith("by distance to a depth edge: 0-2 px")
    assert lines[-1].startswith("overall: L1")
    assert (tmp_path / "e" / "metrics.json").is_file()
    assert_one_line_error(cli("eval", run, "--data", tmp_path / "none", "--out", tmp_path / "e2"),
                          "no such dataset directory")


def test_errors_inside_and_outside_the_trained_range_are_apart(run_and_data, tmp_path, monkeypatch):
    """Pixels whose true depth lies within the training layouts' depths, and the rest,
    each summarised on their own (they partition the pixels)."""
    import importlib

    from optisim.factory.dataset import trained_range

    evaluate_module = importlib.import_module("optisim.train.evaluate")  # the package exports the function

    assert trained_range({"kind": "composed", "recipe": {"layout": {"depth_min": 0.5, "depth_max": 2.8}}}) == (0.5, 2.8)
    assert trained_range({"kind": "rendered", "recipe": {}}) is None
    run, bench = run_and_data
    monkeypatch.setattr(evaluate_module, "training_range", lambda record: (1.0, 1.5))
    m = evaluate(run, bench, None, progress=False)
    samples, _ = predictions(run, bench)
    p = np.concatenate([s[0][s[2]] for s in samples]).astype(np.float64)
    g = np.concatenate([s[1][s[2]] for s in samples]).astype(np.float64)
    inside = (g >= 1.0) & (g <= 1.5)
    assert 0 < inside.sum() < g.size
    assert m["trained_range_m"] == [1.0, 1.5]
    assert m["inside_trained_range"]["pixels"] == inside.sum()
    assert m["outside_trained_range"]["pixels"] == (~inside).sum()
    assert m["inside_trained_range"]["l1_m"] == pytest.approx(np.abs(p - g)[inside].mean(), rel=1e-5)
    assert m["outside_trained_range"]["l1_m"] == pytest.approx(np.abs(p - g)[~inside].mean(), rel=1e-5)


def test_the_error_figure_shows_the_error_by_edge_distance(run_and_data, tmp_path, monkeypatch):
    """The third panel's bars are the bands' L1 in cm, labelled with their pixel shares."""
    from optisim.train import plots

    run, bench = run_and_data
    m = evaluate(run, bench, None, progress=False)
    drawn = {}
    monkeypatch.setattr(plots, "_save", lambda fig, path: drawn.update(fig=fig))
    plots.plot_error_vs_distance(m, tmp_path / "e.png")
    edge_panel = drawn["fig"].axes[2]
    bands = [r for r in m["by_edge_distance"] if r["pixels"]]
    assert [b.get_height() for b in edge_panel.patches] == pytest.approx([100 * r["l1_m"] for r in bands])
    assert [t.get_text() for t in edge_panel.texts] == [f"{100 * r['share']:.0f} %" for r in bands]
