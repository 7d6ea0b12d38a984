"""Small synthetic datasets in the factory's format, with depth encoded as the optics do.

Each projected dot is drawn where its blurred image fires events: a ring whose
diameter is Eq. 1's blur diameter at the depth of the surface it lands on, with fewer
events the wider the blur (Remark 1). The counts are Poisson. This is not the factory's
renderer, only a stand-in with the same cue, so the training stage can be tested alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from optisim.config import CameraConfig, SensorConfig, to_dict
from optisim.factory.shard import ShardData, write_shard
from optisim.io import sha256_file, stable_hash, write_json
from optisim.optics import blur_diameter_px


def tiny_camera(width: int = 96, height: int = 64) -> CameraConfig:
    """The small preset's lens and pixel pitch (blur of 2-12 px) on a smaller sensor."""
    return CameraConfig(sensor=SensorConfig(width, height, 19.44e-6))


def depth_layout(rng: np.random.Generator, h: int, w: int, object_distance: float | None) -> np.ndarray:
    """A composed depth map: a slanted plane with rectangles in front, or the benchmark box."""
    if object_distance is not None:
        depth = np.zeros((h, w), np.float32)  # blank background: no return
        depth[h // 5: h - h // 5, w // 5: w - w // 5] = object_distance
        return depth
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    depth = rng.uniform(0.6, 2.8) + rng.uniform(-0.3, 0.3) * (x - 0.5) + rng.uniform(-0.3, 0.3) * (y - 0.5)
    for _ in range(rng.integers(1, 4)):
        top, left = rng.integers(0, h - h // 4), rng.integers(0, w - w // 4)
        bh, bw = rng.integers(h // 4, h // 2 + 1), rng.integers(w // 4, w // 2 + 1)
        depth[top:top + bh, left:left + bw] = rng.uniform(0.6, 2.8)
    if rng.random() < 0.3:  # a region with no return
        top, left = rng.integers(0, h // 2), rng.integers(0, w // 2)
        depth[top:top + h // 3, left:left + w // 3] = 0.0
    return np.clip(depth, 0.0, 2.9).astype(np.float32) * (depth > 0)


def event_frame_of(rng: np.random.Generator, depth: np.ndarray, camera: CameraConfig,
                   spacing: float = 9.0) -> np.ndarray:
    """Poisson event counts of a jittered dot grid imaged at ``depth`` (shape (H, W))."""
    h, w = depth.shape
    lens = camera.lens
    rate = np.zeros((h, w), np.float64)
    for cy in np.arange(spacing / 2, h, spacing):
        for cx in np.arange(spacing / 2, w, spacing):
            y, x = cy + rng.uniform(-spacing / 4, spacing / 4), cx + rng.uniform(-spacing / 4, spacing / 4)
            z = depth[min(int(y), h - 1), min(int(x), w - 1)]
            if z <= 0:
                continue
            d = max(float(blur_diameter_px(z, lens.focal_length, lens.f_number, lens.focus_distance,
                                           camera.sensor.pixel_pitch)), 1.0)
            reach = int(d / 2 + 2)
            top, left = max(int(y) - reach, 0), max(int(x) - reach, 0)
            yy, xx = np.mgrid[top:min(int(y) + reach + 1, h), left:min(int(x) + reach + 1, w)]
            ring = np.abs(np.hypot(yy - y, xx - x) - d / 2) < 0.8
            rate[top:top + ring.shape[0], left:left + ring.shape[1]] += ring * (6.0 / np.sqrt(d))
    return rng.poisson(rate).astype(np.float32)


def write_synthetic_dataset(root: Path, *, samples: int = 12, shards: int = 2, camera: CameraConfig | None = None,
                            seed: int = 0, object_distances: list[float] | None = None) -> Path:
    """Write ``samples`` synthetic samples over ``shards`` shards and a manifest under ``root``."""
    camera = camera or tiny_camera()
    h, w = camera.sensor.height, camera.sensor.width
    root.mkdir(parents=True, exist_ok=True)
    recipe = {"synthetic": True, "samples": samples, "seed": seed, "object_distances": object_distances}
    entries = []
    for k, rows in enumerate(np.array_split(np.arange(samples), shards)):
        frames, depths, seeds, dists = [], [], [], []
        for i in rows:
            rng = np.random.default_rng([seed, int(i)])
            dist = None if object_distances is None else object_distances[int(i) % len(object_distances)]
            depth = depth_layout(rng, h, w, dist)
            frames.append(event_frame_of(rng, depth, camera)[None])
            depths.append(depth)
            seeds.append(seed * 100003 + int(i))
            dists.append(np.nan if dist is None else dist)
        depth = np.stack(depths)
        data = ShardData(event_frame=np.stack(frames), depth=depth, valid=(depth > 0).astype(np.uint8),
                         index=rows.astype(np.int64), seed=np.array(seeds, np.int64),
                         object_distance=np.array(dists, np.float32))
        name = f"shard-{k:05d}.h5"
        write_shard(root / name, data, {"kind": "composed", "shard_index": k, "camera": to_dict(camera),
                                        "aperture": "open", "focus_distance": camera.focus_distance})
        entries.append({"file": name, "samples": len(rows), "sha256": sha256_file(root / name)})
    write_json(root / "manifest.json", {
        "format": "optisim-dataset/1", "kind": "composed", "recipe": recipe, "recipe_hash": stable_hash(recipe),
        "version": "0.1.0", "camera": to_dict(camera), "aperture": "open",
        "focus_distance": camera.focus_distance, "shards": entries,
    })
    return root


def tiny_config(**overrides):
    """A training config small enough for a test on these datasets (seconds on a CPU)."""
    from optisim.config import apply_overrides, from_dict
    from optisim.train.config import TrainConfig

    table = {"epochs": 2, "batch_size": 4, "model": {"widths": [4, 8, 16]}, "data": {"crop": [32, 48]},
             "optim": {"lr": 3e-3}}
    return from_dict(TrainConfig, apply_overrides(table, [f"{k}={v}" for k, v in overrides.items()]))


@pytest.fixture
def one_thread():
    """Run torch on one thread: on a busy 2-core machine, tiny ops on two threads wait
    on each other far longer than they compute."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
