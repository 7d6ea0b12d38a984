"""The PyTorch Dataset over a built dataset directory: contents, crops, flips, noise, workers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from optisim.errors import OptisimError
from optisim.factory.dataset import AugmentConfig, EventDepthDataset, perturb_counts, split_mask
from optisim.factory.shard import ShardData, write_shard
from optisim.io import sha256_file, write_json

H, W = 24, 40


def random_shard(rng: np.random.Generator, n: int, start: int, channels: int = 1) -> ShardData:
    depth = rng.uniform(0.5, 3.0, (n, H, W)).astype(np.float32)
    valid = (rng.random((n, H, W)) < 0.8).astype(np.uint8)
    depth[valid == 0] = 0.0
    distance = rng.uniform(0.5, 2.5, n).astype(np.float32)
    distance[::2] = np.nan
    return ShardData(event_frame=rng.poisson(0.7, (n, channels, H, W)).astype(np.float32), depth=depth, valid=valid,
                     index=np.arange(start, start + n), seed=rng.integers(0, 2**31, n), object_distance=distance)


def write_dataset(root, shards: list[ShardData]):
    """Shards and a manifest in the factory's layout."""
    root.mkdir(parents=True, exist_ok=True)
    entries = []
    for k, data in enumerate(shards):
        name = f"shard-{k:05d}.h5"
        write_shard(root / name, data, {"kind": "composed", "shard_index": k})
        entries.append({"file": name, "samples": len(data), "sha256": sha256_file(root / name)})
    write_json(root / "manifest.json", {"format": "optisim-dataset/1", "kind": "composed", "recipe": {},
                                        "recipe_hash": "0", "version": "0.1.0", "camera": {}, "aperture": "w",
                                        "focus_distance": 0.5, "shards": entries})
    return root


def coded_shard(n: int) -> ShardData:
    """Samples whose every pixel tells its (row, column), in depth and in events alike."""
    rows, cols = np.mgrid[0:H, 0:W]
    depth = np.broadcast_to(1.0 + rows / 100 + cols / 10000, (n, H, W)).astype(np.float32)
    events = (10 * depth)[:, None].copy()
    valid = np.broadcast_to((cols % 3 != 0), (n, H, W)).astype(np.uint8)
    return ShardData(event_frame=events, depth=depth.copy(), valid=valid.copy(), index=np.arange(n),
                     seed=np.zeros(n, np.int64), object_distance=np.full(n, np.nan, np.float32))


@pytest.fixture
def dataset_dir(tmp_path):
    rng = np.random.default_rng(7)
    shards = [random_shard(rng, 5, 0), random_shard(rng, 3, 5)]
    return write_dataset(tmp_path / "data", shards), shards


def test_items_are_what_the_shards_hold(dataset_dir):
    root, shards = dataset_dir
    ds = EventDepthDataset(root)
    assert len(ds) == 8 and ds.frame_shape == (1, H, W)
    i = 0
    for data in shards:
        for row in range(len(data)):
            item = ds[i]
            assert item["event_frame"].dtype == torch.float32 and item["event_frame"].shape == (1, H, W)
            np.testing.assert_array_equal(item["event_frame"].numpy(), data.event_frame[row])
            np.testing.assert_array_equal(item["depth"].numpy()[0], data.depth[row])
            assert item["valid"].dtype == torch.bool
            np.testing.assert_array_equal(item["valid"].numpy()[0], data.valid[row].astype(bool))
            assert int(item["index"]) == data.index[row]
            expected = data.object_distance[row]
            got = float(item["object_distance"])
            assert (math.isnan(got) and math.isnan(expected)) or got == pytest.approx(float(expected))
            i += 1
    with pytest.raises(IndexError):
        ds[8]


def test_two_worker_loader_gives_the_same_batches(dataset_dir):
    root, _ = dataset_dir
    ds = EventDepthDataset(root, crop=(16, 16), augment=True, seed=3)
    ds.set_epoch(2)
    single = list(DataLoader(ds, batch_size=3, num_workers=0))
    double = list(DataLoader(ds, batch_size=3, num_workers=2))
    assert len(single) == len(double) == 3
    for a, b in zip(single, double):
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, equal_nan=True)


def test_crops_and_flips_move_input_and_depth_together(tmp_path):
    root = write_dataset(tmp_path / "coded", [coded_shard(6)])
    flips = AugmentConfig(hflip=True, vflip=True, gain=(1.0, 1.0), poisson=False, background_rate=0.0)
    ds = EventDepthDataset(root, crop=(10, 15), augment=flips, seed=1)
    seen_h, seen_v = set(), set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            item = ds[i]
            depth, events, valid = item["depth"][0].numpy(), item["event_frame"][0].numpy(), item["valid"][0].numpy()
            assert depth.shape == (10, 15)
            np.testing.assert_allclose(events, 10 * depth, rtol=1e-6)  # same pixels in input and target
            rows = np.rint((depth - 1.0) * 100).astype(int)
            cols = np.rint((depth - 1.0 - rows / 100) * 10000).astype(int)
            np.testing.assert_array_equal(valid, cols % 3 != 0)  # the mask travelled with them
            # a crop of the frame: rows and columns are consecutive, in some direction
            assert set(np.abs(np.diff(rows[:, 0]))) == {1} and set(np.abs(np.diff(cols[0]))) == {1}
            seen_v.add(rows[1, 0] < rows[0, 0])
            seen_h.add(cols[0, 1] < cols[0, 0])
            assert 0 <= rows.min() and rows.max() < H and 0 <= cols.min() and cols.max() < W
    assert seen_h == {False, True} and seen_v == {False, True}  # both flips happen, and not always


def test_flips_are_opt_in(tmp_path):
    root = write_dataset(tmp_path / "coded", [coded_shard(4)])
    ds = EventDepthDataset(root, crop=(10, 15), augment=True, seed=1)
    for epoch in range(5):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            depth = ds[i]["depth"][0].numpy()
            assert (np.diff(depth[:, 0]) > 0).all() and (np.diff(depth[0]) > 0).all()


def test_augmentation_is_a_function_of_seed_epoch_and_sample(dataset_dir):
    root, _ = dataset_dir
    a = EventDepthDataset(root, crop=(12, 12), augment=True, seed=5)
    b = EventDepthDataset(root, crop=(12, 12), augment=True, seed=5)
    a.set_epoch(1)
    b.set_epoch(1)
    torch.testing.assert_close(a[4]["event_frame"], b[4]["event_frame"], rtol=0, atol=0)
    b.set_epoch(2)
    assert not torch.equal(a[4]["depth"], b[4]["depth"]) or not torch.equal(a[4]["event_frame"], b[4]["event_frame"])


def test_count_noise_statistics():
    rng = np.random.default_rng(0)
    # background events on a blank frame: a Poisson rate per pixel
    blank = np.zeros((1, 200, 200), np.float32)
    noise = perturb_counts(blank, rng, AugmentConfig(gain=(1, 1), poisson=False, background_rate=0.01))
    assert noise.mean() == pytest.approx(0.01, abs=4 * math.sqrt(0.01 / noise.size))
    # Poisson resampling keeps the mean count
    frame = np.full((1, 200, 200), 3.0, np.float32)
    resampled = perturb_counts(frame, rng, AugmentConfig(gain=(1, 1), poisson=True, background_rate=0.0))
    assert resampled.mean() == pytest.approx(3.0, abs=4 * math.sqrt(3.0 / frame.size))
    assert resampled.var() == pytest.approx(3.0, rel=0.05)  # and has Poisson variance
    # the gain is log-uniform within its range
    config = AugmentConfig(gain=(0.5, 2.0), poisson=False, background_rate=0.0)
    gains = np.array([perturb_counts(frame[:, :1, :1], rng, config).item() / 3.0 for _ in range(2000)])
    assert gains.min() >= 0.5 and gains.max() <= 2.0
    log_gain = np.log(gains)
    assert log_gain.mean() == pytest.approx(0.0, abs=4 * (2 * math.log(2) / math.sqrt(12)) / math.sqrt(2000))


def test_split_is_a_disjoint_stable_hold_out(dataset_dir):
    root, _ = dataset_dir
    train = EventDepthDataset(root, split="train", val_fraction=0.3)
    val = EventDepthDataset(root, split="val", val_fraction=0.3)
    assert set(train.positions).isdisjoint(val.positions)
    assert set(train.positions) | set(val.positions) == set(range(8))
    # the split of a sample depends on its position only, not on the dataset size
    np.testing.assert_array_equal(split_mask(8, "val", 0.3), split_mask(1000, "val", 0.3)[:8])
    assert split_mask(20000, "val", 0.3).mean() == pytest.approx(0.3, abs=0.02)


def assert_raises_one_line(make, fragment: str) -> None:
    with pytest.raises(OptisimError) as err:
        make()
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_bad_inputs_are_one_line_errors(tmp_path, dataset_dir):
    root, _ = dataset_dir
    assert_raises_one_line(lambda: EventDepthDataset(tmp_path / "nope"), "no such dataset directory")
    assert_raises_one_line(lambda: EventDepthDataset(tmp_path), "no manifest.json")
    assert_raises_one_line(lambda: EventDepthDataset(root, crop=(H + 1, W)), "does not fit")
    assert_raises_one_line(lambda: EventDepthDataset(root, split="test"), "split must be")
    (root / "shard-00001.h5").rename(tmp_path / "moved.h5")
    assert_raises_one_line(lambda: EventDepthDataset(root), "shard-00001.h5: shard listed in the manifest is missing")
    manifest = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps({**manifest, "complete": False}))
    assert_raises_one_line(lambda: EventDepthDataset(root), "the build is incomplete")
    (root / "manifest.json").write_text('{"format": "something-else"}')
    assert_raises_one_line(lambda: EventDepthDataset(root), "not an optisim dataset manifest")
    (root / "manifest.json").write_text("{not json")
    assert_raises_one_line(lambda: EventDepthDataset(root), "not valid JSON")


def test_a_shard_shorter_than_its_manifest_entry_is_named(dataset_dir):
    root, _ = dataset_dir
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["shards"][1]["samples"] = 4  # the file holds 3
    (root / "manifest.json").write_text(json.dumps(manifest))
    ds = EventDepthDataset(root)
    assert_raises_one_line(lambda: ds[6], "shard-00001.h5: holds 3 samples, the manifest lists 4")


def test_a_small_dataset_is_read_into_memory_with_the_same_items(dataset_dir, monkeypatch):
    # the items, crops and augmentation alike, whether read per item from HDF5 or from memory
    from optisim.factory import dataset as reader

    root, _ = dataset_dir
    small = EventDepthDataset(root, crop=(16, 24), augment=True, seed=3)
    monkeypatch.setattr(reader, "IN_MEMORY_BYTES", 0)
    large = EventDepthDataset(root, crop=(16, 24), augment=True, seed=3)
    assert small.in_memory and not large.in_memory
    for i in range(len(small)):
        a, b = small[i], large[i]
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]) or (key == "object_distance" and a[key].isnan() and b[key].isnan())
    assert all(isinstance(f, dict) for f in small._files.values())
    assert not any(isinstance(f, dict) for f in large._files.values())
