"""The on-disk format of a dataset shard: one HDF5 file of training samples.

A shard holds N samples of one configuration (aperture, focus distance, camera):

====================  =====================  ============================================
dataset               shape, dtype           meaning
====================  =====================  ============================================
``event_frame``       (N, C, H, W) float32   the network input (C = 1 for the paper's
                                             event frame: both polarities counted alike)
``depth``             (N, H, W) float32      ground-truth depth in metres, 0 = no return
``valid``             (N, H, W) uint8        1 where ``depth`` is a measured return
``meta/index``        (N,) int64             sample index within the whole dataset
``meta/seed``         (N,) int64             the seed the sample was drawn from
``meta/object_distance``  (N,) float32      distance of the benchmark object (box) in
                                             metres, NaN for samples without one
====================  =====================  ============================================

File attributes: ``format`` (:data:`FORMAT`), ``kind`` (``composed`` or ``rendered``),
``shard_index``, ``recipe_hash``, ``aperture``, ``aperture_sha256``,
``focus_distance``, ``representation`` and ``camera`` (JSON). Files are written with no
timestamps so a shard's bytes are a pure function of its contents.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np

FORMAT = "optisim-shard/1"
_COMPRESSION = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


@dataclasses.dataclass
class ShardData:
    """The arrays of one shard (see the module docstring for shapes)."""

    event_frame: np.ndarray
    depth: np.ndarray
    valid: np.ndarray
    index: np.ndarray
    seed: np.ndarray
    object_distance: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.event_frame)
        if self.event_frame.ndim != 4:
            raise ValueError(f"event_frame must be (N, C, H, W), got {self.event_frame.shape}")
        hw = self.event_frame.shape[2:]
        for name in ("depth", "valid"):
            arr = getattr(self, name)
            if arr.shape != (n, *hw):
                raise ValueError(f"{name} must be {(n, *hw)}, got {arr.shape}")
        for name in ("index", "seed", "object_distance"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must have shape ({n},)")

    def __len__(self) -> int:
        return len(self.event_frame)


def write_shard(path: str | Path, data: ShardData, attrs: dict[str, Any]) -> None:
    """Write ``data`` to a new HDF5 file at ``path`` (the caller renames it into place).

    ``attrs`` values that are not numbers or strings are stored as JSON strings.
    """
    n, c, h, w = data.event_frame.shape
    with h5py.File(path, "w", track_order=False) as f:
        f.attrs["format"] = FORMAT
        for key, value in sorted(attrs.items()):
            f.attrs[key] = value if isinstance(value, (int, float, str, np.integer, np.floating)) else json.dumps(value)

        def put(name: str, array: np.ndarray, dtype: Any, chunk: tuple[int, ...] | None) -> None:
            f.create_dataset(name, data=np.asarray(array, dtype=dtype), chunks=chunk, track_times=False,
                             **(_COMPRESSION if chunk else {}))

        put("event_frame", data.event_frame, np.float32, (1, c, h, w))
        put("depth", data.depth, np.float32, (1, h, w))
        put("valid", data.valid, np.uint8, (1, h, w))
        put("meta/index", data.index, np.int64, None)
        put("meta/seed", data.seed, np.int64, None)
        put("meta/object_distance", data.object_distance, np.float32, None)


def read_attrs(f: h5py.File) -> dict[str, Any]:
    """File attributes with the JSON-encoded ones decoded."""
    out: dict[str, Any] = {}
    for key, value in f.attrs.items():
        if isinstance(value, bytes):
            value = value.decode()
        if isinstance(value, str) and value[:1] in "[{":
            try:
                value = json.loads(value)
            except json.JSONDecodeError:
                pass
        out[key] = value.item() if isinstance(value, np.generic) else value
    return out


def read_shard(path: str | Path) -> tuple[ShardData, dict[str, Any]]:
    """Read a whole shard into memory (for tests and small tools; training streams)."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not an optisim shard (format {f.attrs.get('format')!r})")
        data = ShardData(
            event_frame=f["event_frame"][...],
            depth=f["depth"][...],
            valid=f["valid"][...],
            index=f["meta/index"][...],
            seed=f["meta/seed"][...],
            object_distance=f["meta/object_distance"][...],
        )
        return data, read_attrs(f)
