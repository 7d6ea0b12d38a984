"""ONNX export: dynamic batch and frame size, onnxruntime equal to torch, one-line errors."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime
import pytest
import torch

from optisim.train.checkpoint import load_trained_model
from optisim.train.export import PARITY_TOLERANCE
from optisim.train.loop import train_model
from conftest import assert_one_line_error
from train_synthetic import one_thread, tiny_config, write_synthetic_dataset  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    torch.set_num_threads(1)
    config = tiny_config(epochs=1, **{"model.stem_stride": 2, "model.widths": "[4, 8, 16, 16]"})
    return train_model(config, write_synthetic_dataset(root / "data", samples=4, shards=1), root / "run",
                       progress=False)


def test_onnx_matches_torch_at_any_batch_and_frame_size(run, tmp_path, cli):
    result = cli("export", run, "--onnx", tmp_path / "net.onnx")
    assert result.code == 0, result.err
    reported = float(result.out.split("max |onnxruntime - torch| = ")[1].split()[0])
    assert 0 <= reported < PARITY_TOLERANCE
    proto = onnx.load(str(tmp_path / "net.onnx"))
    dims = [d.dim_param or d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim]
    assert dims[1] == 1 and all(isinstance(d, str) and d for d in (dims[0], dims[2], dims[3]))  # symbolic
    meta = {p.key: p.value for p in proto.metadata_props}
    assert json.loads(meta["model_config"])["stem_stride"] == 2 and "metres" in meta["output"]

    model, _, _ = load_trained_model(run)
    session = onnxruntime.InferenceSession(str(tmp_path / "net.onnx"), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(1)
    for shape in [(3, 1, 33, 50), (1, 1, 180, 320), (1, 1, 1, 1), (2, 1, 64, 96)]:
        x = rng.poisson(1.0, size=shape).astype(np.float32)
        ours = model(torch.from_numpy(x)).detach().numpy()
        theirs = session.run(None, {"event_frame": x})[0]
        assert theirs.shape == (shape[0], 1, *shape[2:])
        assert np.abs(theirs - ours).max() < PARITY_TOLERANCE
        assert theirs.min() >= 0.3 - 1e-6 and theirs.max() <= 3.0 + 1e-6  # the bounded output is in the graph


def test_export_refuses_bad_names(run, tmp_path, cli):
    assert_one_line_error(cli("export", run, "--onnx", tmp_path / "net.txt"), "must end in .onnx")
    assert_one_line_error(cli("export", tmp_path / "norun", "--onnx", tmp_path / "x.onnx"), "no such run directory")
    assert not (tmp_path / "x.onnx").exists() and not (tmp_path / "net.txt").exists()
