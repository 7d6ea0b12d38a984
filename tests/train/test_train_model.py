"""The depth network: size, bounded metric output, built-in normalisation, and that it can learn."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from optisim.config import from_dict
from optisim.train.config import ModelConfig, TrainConfig, load_train_config
from optisim.train.loop import masked_l1
from optisim.train.model import DepthNet, count_parameters
from conftest import REPO
from train_synthetic import depth_layout, event_frame_of, one_thread, tiny_camera  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


def test_default_and_recipe_models_are_compact():
    assert 100_000 < count_parameters(DepthNet(ModelConfig())) <= 2_000_000
    for recipe in ("nightsight", "quick"):
        config = load_train_config(REPO / "train" / f"{recipe}.toml")
        assert count_parameters(DepthNet(config.model)) <= 2_000_000


@pytest.mark.parametrize("stem_stride", [1, 2])
def test_output_has_the_input_size_and_stays_in_the_depth_range(stem_stride):
    config = ModelConfig(widths=(4, 8, 16, 32), min_depth=0.3, max_depth=3.0, stem_stride=stem_stride)
    net = DepthNet(config).eval()
    with torch.no_grad():
        for shape in [(1, 1, 37, 53), (2, 1, 16, 16), (1, 1, 5, 9)]:
            for scale in (0.0, 1.0, 1e6):
                depth = net(torch.full(shape, scale))
                assert depth.shape == (shape[0], 1, *shape[2:])
                assert depth.min() >= 0.3 and depth.max() <= 3.0


def test_normalisation_is_log1p_of_counts_inside_the_model():
    net = DepthNet(ModelConfig(widths=(4, 8), count_scale=2.0))
    x = torch.tensor([0.0, 2 * (np.e - 1), -5.0])
    torch.testing.assert_close(net.normalise(x), torch.tensor([0.0, 1.0, 0.0]))


def test_masked_l1_ignores_invalid_pixels():
    pred = torch.tensor([[1.0, 2.0, 9.0]])
    depth = torch.tensor([[1.5, 1.0, 0.0]])
    loss, count = masked_l1(pred, depth, torch.tensor([[True, True, False]]))
    assert count == 2 and float(loss) == pytest.approx((0.5 + 1.0) / 2)


def test_overfits_a_tiny_batch():
    camera = tiny_camera(48, 32)
    rng = np.random.default_rng(0)
    depths = [depth_layout(rng, 32, 48, None) for _ in range(2)]
    x = torch.from_numpy(np.stack([event_frame_of(rng, d, camera)[None] for d in depths]))
    depth = torch.from_numpy(np.stack(depths))[:, None]
    valid = depth > 0
    torch.manual_seed(0)
    net = DepthNet(from_dict(TrainConfig, {"model": {"widths": [8, 16, 32]}}).model)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    losses = []
    for _ in range(150):
        loss, _ = masked_l1(net(x), depth, valid)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert min(losses[-10:]) < losses[0] / 10, (losses[0], losses[-10:])
