"""Training runs: what a run directory records, resuming bit-identically, refusing mismatches."""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from optisim.config import to_dict
from optisim.errors import OptisimError
from optisim.factory.dataset import split_mask
from optisim.factory.shard import read_shard
from optisim.io import sha256_file
from optisim.train import loop
from optisim.train.checkpoint import load_trained_model
from optisim.train.config import ModelConfig, OptimConfig, load_train_config
from optisim.train.loop import learning_rate, recompute_batch_norm, train_model
from optisim.train.model import DepthNet
from conftest import REPO, assert_one_line_error
from train_synthetic import one_thread, tiny_config, write_synthetic_dataset  # noqa: F401

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("train") / "data", samples=10, shards=2)


def log_rows(run):
    with (run / "train_log.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_run_directory_records_config_data_log_and_curve(data, tmp_path):
    config = tiny_config(epochs=2, **{"data.val_fraction": 0.3})
    run = train_model(config, data, tmp_path / "run", progress=False)
    assert json.loads((run / "config.json").read_text()) == to_dict(config)
    record = json.loads((run / "run.json").read_text())
    assert record["train_data"]["manifest_sha256"] == sha256_file(data / "manifest.json")
    assert record["val_data"]["samples"] + record["train_data"]["samples"] == 10
    assert record["val_data"]["samples"] > 0
    # the mean valid depth of the training split, recomputed from the shards
    shards = [read_shard(data / f"shard-0000{k}.h5")[0] for k in range(2)]
    depth = np.concatenate([s.depth for s in shards])
    valid = np.concatenate([s.valid for s in shards]).astype(bool)
    train = split_mask(10, "train", 0.3)
    expected = depth[train][valid[train]].astype(np.float64).mean()
    assert record["train_data"]["mean_depth_m"] == pytest.approx(expected, rel=1e-9)
    rows = log_rows(run)
    steps = math.ceil(record["train_data"]["samples"] / config.batch_size)
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert [int(r["steps"]) for r in rows] == [steps, 2 * steps]
    assert all(float(r["train_l1_m"]) > 0 and float(r["val_l1_m"]) > 0 for r in rows)
    png = (run / "loss_curve.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("interval, drawn", [(3600.0, [3]), (0.0, [1, 2, 3])])
def test_the_loss_curve_is_redrawn_at_most_once_a_minute_and_always_at_the_end(data, tmp_path, monkeypatch,
                                                                              interval, drawn):
    # short epochs (a benchmark's) would spend much of their time drawing
    epochs = []
    monkeypatch.setattr(loop, "PLOT_INTERVAL_S", interval)
    monkeypatch.setattr(loop, "plot_loss_curve", lambda rows, path: epochs.append(len(rows)))
    train_model(tiny_config(epochs=3), data, tmp_path / "run", progress=False)
    assert epochs == drawn


def test_schedule_warms_up_peaks_and_decays_to_its_floor():
    optim = OptimConfig(lr=1e-2, warmup_fraction=0.1, final_lr_fraction=0.01)
    lrs = [learning_rate(s, 100, optim) for s in range(100)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[9] == pytest.approx(1e-2)  # 10 warm-up steps, linear
    assert max(lrs) == pytest.approx(1e-2)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:]))  # then never rises
    assert lrs[-1] == pytest.approx(1e-4)  # and ends at final_lr_fraction * lr
    midway = 10 + (100 - 10 - 1) / 2  # half-way through the cosine: the mean of peak and floor
    assert learning_rate(int(midway), 100, optim) == pytest.approx((1e-2 + 1e-4) / 2, rel=0.02)
    flat = OptimConfig(lr=1e-2, schedule="constant", warmup_fraction=0.0)
    assert {learning_rate(s, 50, flat) for s in range(50)} == {1e-2}


def test_resume_continues_bit_identically(data, tmp_path, monkeypatch):
    config = tiny_config(epochs=3)
    straight = train_model(config, data, tmp_path / "straight", progress=False)

    real_save = loop.save_checkpoint

    def save_then_stop(path, model, optimizer, *, epoch, step):
        real_save(path, model, optimizer, epoch=epoch, step=step)
        if epoch == 1:
            raise KeyboardInterrupt  # killed right after the first epoch's checkpoint

    monkeypatch.setattr(loop, "save_checkpoint", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        train_model(config, data, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(loop, "save_checkpoint", real_save)
    assert [r["epoch"] for r in log_rows(tmp_path / "resumed")] == ["1"]
    resumed = train_model(config, data, tmp_path / "resumed", resume=True, progress=False)

    a, b = load_file(straight / "checkpoint.safetensors"), load_file(resumed / "checkpoint.safetensors")
    assert a.keys() == b.keys() and any(k.startswith("optimizer.") for k in a)
    for key in a:
        assert (a[key] == b[key]).all(), key
    drop_time = [{k: v for k, v in r.items() if k != "seconds"} for r in log_rows(straight)]
    assert drop_time == [{k: v for k, v in r.items() if k != "seconds"} for r in log_rows(resumed)]
    # a finished run has nothing left to do, and resuming it changes nothing
    train_model(config, data, resumed, resume=True, progress=False)
    assert (load_file(resumed / "checkpoint.safetensors")["model.head.weight"] == a["model.head.weight"]).all()


def test_a_dataset_whose_mask_has_moved_keeps_its_runs(data, tmp_path):
    """`dataset build --resume` takes up a dataset whose mask file has moved: it rewrites the
    manifest (the recipe names the path) and keeps every shard. A network trained on it is
    the same data's and is taken up, not trained again; other samples are other data, and a
    run recorded before runs held the samples' checksum still needs the same manifest."""
    config = tiny_config(epochs=1)
    moved = tmp_path / "moved"
    shutil.copytree(data, moved)
    run = train_model(config, moved, tmp_path / "run", progress=False)
    weights = (run / "checkpoint.safetensors").read_bytes()
    manifest = json.loads((moved / "manifest.json").read_text())
    (moved / "manifest.json").write_text(json.dumps({**manifest, "aperture": "renamed",
                                                     "recipe_hash": "0" * 64}))
    assert loop.can_resume(run, config, moved)
    train_model(config, moved, run, resume=True, progress=False)
    assert (run / "checkpoint.safetensors").read_bytes() == weights
    assert len(log_rows(run)) == 1
    other = write_synthetic_dataset(tmp_path / "other", samples=10, shards=2, seed=9)
    assert not loop.can_resume(run, config, other)
    record = json.loads((run / "run.json").read_text())
    del record["train_data"]["samples_sha256"]
    (run / "run.json").write_text(json.dumps(record))
    assert not loop.can_resume(run, config, moved)


def test_checkpoint_of_another_model_is_refused(data, tmp_path, cli):
    small = train_model(tiny_config(epochs=1, **{"model.widths": "[4, 8]"}), data, tmp_path / "small",
                        progress=False)
    other = train_model(tiny_config(epochs=1), data, tmp_path / "other", progress=False)
    shutil.copy(small / "checkpoint.safetensors", other / "checkpoint.safetensors")
    with pytest.raises(OptisimError, match=r"checkpoint of a different model \(widths: \[4, 8\] -> \[4, 8, 16\]\)"):
        load_trained_model(other)
    assert_one_line_error(cli("eval", other, "--data", data, "--out", tmp_path / "eval"), "different model", "widths")
    assert not (tmp_path / "eval" / "metrics.json").exists()


def test_resume_refuses_another_config_or_dataset(data, tmp_path, cli):
    quick = REPO / "train" / "quick.toml"
    sets = ["--no-progress", "--set", "epochs=1", "--set", "model.widths=[4,8]", "--set", "data.crop=[32,48]"]
    args = ["train", quick, "--data", data, "--out", tmp_path / "run", *sets]
    result = cli(*args)
    assert result.code == 0, result.err
    assert "trained 1 epochs" in result.out
    assert_one_line_error(cli(*args), "already holds a training run", "--resume")
    assert_one_line_error(cli(*args, "--resume", "--set", "optim.lr=0.5"), "another config", "optim.lr: 0.003 -> 0.5")
    other = write_synthetic_dataset(tmp_path / "other", samples=4, shards=1, seed=9)
    assert_one_line_error(cli("train", quick, "--data", other, "--out", tmp_path / "run", *sets, "--resume"),
                          "trained on another dataset")
    assert_one_line_error(cli("train", quick, "--data", data, "--out", tmp_path / "new", *sets, "--resume"),
                          "nothing to resume")


def test_bad_inputs_are_one_line_errors(data, tmp_path, cli):
    quick = REPO / "train" / "quick.toml"
    out = ["--out", tmp_path / "run"]
    assert_one_line_error(cli("train", quick, "--data", tmp_path / "missing", *out), "no such dataset directory")
    assert_one_line_error(cli("train", quick, "--data", data, *out, "--set", "model.widht=3"),
                          "model.widht: unknown key")
    assert_one_line_error(cli("train", quick, "--data", data, *out, "--set", "optim.lr=-1"), "optim.lr")
    assert_one_line_error(cli("train", tmp_path / "none.toml", "--data", data, *out), "none.toml: no such file")
    assert_one_line_error(cli("train", quick, "--data", data, *out, "--set", "data.crop=[500,500]"), "does not fit")
    assert_one_line_error(cli("eval", tmp_path / "norun", "--data", data, "--out", tmp_path / "e"),
                          "no such run directory")
    # layouts beyond the network's output range: it could never predict their depths
    far = shutil.copytree(data, tmp_path / "far")
    manifest = json.loads((far / "manifest.json").read_text())
    manifest["recipe"]["layout"] = {"depth_min": 0.5, "depth_max": 3.3}
    (far / "manifest.json").write_text(json.dumps(manifest))
    assert_one_line_error(cli("train", quick, "--data", far, *out, "--set", "model.max_depth=3.0", "--set",
                              "data.crop=[32,48]"),
                          "layouts span 0.5-3.3 m", "model.max_depth")
    if not torch.cuda.is_available():  # on this machine, asking for CUDA is a user mistake
        assert_one_line_error(cli("train", quick, "--data", data, *out, "--device", "cuda"), "no CUDA device")
    assert not (tmp_path / "run" / "checkpoint.safetensors").exists()


def test_recipes_load_and_document_every_field():
    for name in ("quick", "nightsight"):
        path = REPO / "train" / f"{name}.toml"
        config = load_train_config(path)
        text = path.read_text()
        for key in _leaf_keys(to_dict(config)):  # every field is set explicitly, with a comment beside it
            line = next((ln for ln in text.splitlines() if ln.split("=")[0].strip() == key.split(".")[-1]), None)
            assert line is not None and "#" in line, f"{name}.toml: {key} not documented"
    assert load_train_config(REPO / "train" / "quick.toml", ["epochs=2"]).epochs == 2


def _leaf_keys(table, prefix=""):
    for key, value in table.items():
        if isinstance(value, dict):
            yield from _leaf_keys(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}"


def test_worker_processes_do_not_change_the_result(data, tmp_path):
    runs = [train_model(tiny_config(epochs=1, **{"data.num_workers": n}), data, tmp_path / f"w{n}", progress=False)
            for n in (0, 2)]
    a, b = (load_file(run / "checkpoint.safetensors") for run in runs)
    assert all((a[k] == b[k]).all() for k in a if k.startswith("model."))


def test_batch_norm_statistics_are_re_estimated_with_the_final_weights():
    torch.manual_seed(0)
    net = DepthNet(ModelConfig(widths=(4, 8)))
    first = net.stem[1]  # the first batch norm
    seen = []
    first.register_forward_hook(lambda m, inputs, out: seen.append(inputs[0].detach()))
    batches = [{"event_frame": torch.poisson(torch.full((2, 1, 16, 24), 0.5 * k + 0.5))} for k in range(3)]
    recompute_batch_norm(net, batches, torch.device("cpu"), amp=False, batches=2)  # the first two only
    assert len(seen) == 2
    expected_mean = torch.stack([x.mean(dim=(0, 2, 3)) for x in seen]).mean(0)
    expected_var = torch.stack([x.var(dim=(0, 2, 3), unbiased=True) for x in seen]).mean(0)
    torch.testing.assert_close(first.running_mean, expected_mean)
    torch.testing.assert_close(first.running_var, expected_var)
    assert first.momentum == 0.1  # the training momentum is back


@pytest.mark.parametrize("holdout, estimates", [(0.0, 1), (0.3, 3)])  # 3 epochs: the last, or each
def test_batch_norm_is_re_estimated_where_its_statistics_are_read(data, tmp_path, monkeypatch, holdout, estimates):
    # without a validation loss only the last epoch's statistics are ever read, so a
    # benchmark can afford a whole pass there (few batches cost the W 0.8 cm on the box)
    calls = []
    real = loop.recompute_batch_norm

    def counting(model, loader, device, amp, batches):
        calls.append(batches)
        real(model, loader, device, amp, batches)

    monkeypatch.setattr(loop, "recompute_batch_norm", counting)
    config = tiny_config(epochs=3, bn_batches=2, **{"data.val_fraction": holdout})
    run = train_model(config, data, tmp_path / "run", progress=False)
    assert len(calls) == estimates and set(calls) == {2}
    # the network kept is the one estimated after the last epoch: the same statistics again
    model, config, _ = load_trained_model(run)
    kept = {k: v.clone() for k, v in model.state_dict().items() if "running" in k}
    train_set = loop.EventDepthDataset(data, crop=tuple(config.data.crop) or None, augment=config.data.augment,
                                       seed=config.seed, split="train" if holdout else None, val_fraction=holdout)
    train_set.set_epoch(config.epochs - 1)
    real(model, loop._loader(train_set, config, loop._order(config.seed, config.epochs - 1, len(train_set))),
         torch.device("cpu"), False, 2)
    again = {k: v for k, v in model.state_dict().items() if "running" in k}
    assert kept and all(torch.allclose(kept[k], again[k]) for k in kept)
