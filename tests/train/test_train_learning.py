"""The quick recipe learns depth from blur: trained on composed scenes, it ranks and measures unseen boxes."""

from __future__ import annotations

import numpy as np
import pytest

from optisim.train.config import load_train_config
from optisim.train.evaluate import evaluate
from optisim.train.loop import train_model
from conftest import REPO
from train_synthetic import one_thread, tiny_camera, write_synthetic_dataset  # noqa: F401

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]

DISTANCES = [0.75, 1.0, 1.25, 1.5, 2.0, 2.5]


def test_quick_recipe_beats_the_mean_depth_baseline_on_unseen_boxes(tmp_path):
    camera = tiny_camera(160, 96)
    train = write_synthetic_dataset(tmp_path / "train", samples=48, shards=3, camera=camera, seed=1)
    bench = write_synthetic_dataset(tmp_path / "bench", samples=12, shards=1, camera=camera, seed=2,
                                    object_distances=DISTANCES)
    config = load_train_config(REPO / "train" / "quick.toml", ["epochs=14", "data.crop=[64,96]"])
    run = train_model(config, train, tmp_path / "run", progress=False)
    m = evaluate(run, bench, progress=False)
    rows = m["by_object_distance"]
    print("L1 by distance:", {r["object_distance_m"]: round(r["l1_m"], 3) for r in rows},
          "baseline", round(m["baseline_l1_m"], 3))
    assert m["l1_m"] < 0.4 * m["baseline_l1_m"]
    # depth is decoded, not guessed: the mean predicted depth grows with the box distance
    assert [r["object_distance_m"] for r in rows] == DISTANCES
    predicted = [r["object_distance_m"] + r["bias_m"] for r in rows]
    print("mean predicted depth:", np.round(predicted, 3))
    assert np.all(np.diff(predicted) > 0), predicted
    assert np.all(np.abs(np.array(predicted) - DISTANCES) < 0.3), predicted  # and measures it
