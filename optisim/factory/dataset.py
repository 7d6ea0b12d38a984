"""A PyTorch ``Dataset`` over a built dataset directory (``manifest.json`` + HDF5 shards).

Each item is one sample of the shards (see :mod:`optisim.factory.shard`) as tensors:

=====================  ================  ==========================================
key                    shape, dtype      meaning
=====================  ================  ==========================================
``event_frame``        (C, H, W) float32  events per pixel over the accumulation time
``depth``              (1, H, W) float32  ground-truth depth, metres (0 = no return)
``valid``              (1, H, W) bool     where ``depth`` is a measured return
``index``              () int64           the sample's index within the whole dataset
``object_distance``    () float32         benchmark object distance, metres, NaN if none
=====================  ================  ==========================================

Reading is lazy: ``__init__`` reads the manifest and looks at the first shard's layout
(opening and closing it; all shards of a dataset share it); the HDF5 files an item is read from are opened on first use
in each process, so the dataset is safe in a ``DataLoader`` with forked workers.

Augmentation (random crop, opt-in flips, event-count noise) is a pure function of
``(seed, epoch, sample)``: the same items come out whatever the worker count or order.
Call :meth:`EventDepthDataset.set_epoch` before each epoch.

Flips and the coded aperture: a mirrored event frame shows mirrored PSFs. That is the
image of the same scene through the mirrored mask, so a flip is a valid sample only when
the mask is symmetric about the flip axis: left-right (``hflip``) for the open, pinhole
and W masks; top-bottom (``vflip``) only for the round ones. For the Levin and Zhou masks
neither flip is valid, which is why both are off by default. A flip also mirrors the
projector's baseline (its parallax and its shadows): the image of a rig with the
projector on the other side. So a flip across the baseline's direction is refused for a
dataset whose recipe has one (the default rig's 5 cm along x refuses ``hflip``).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc / Zstd filters compressed shards may use)
import numpy as np
import torch
from torch.utils.data import Dataset

from ..config import require
from ..errors import OptisimError
from ..io import read_json, sha256_file, stable_hash
from .shard import FORMAT as SHARD_FORMAT

#: The manifest format this reader understands.
MANIFEST_FORMAT = "optisim-dataset/1"
#: A dataset of at most this many bytes is read into memory, a shard at a time at its
#: first use in each process: one read per shard instead of five small HDF5 reads per
#: item (a tenth of a short benchmark's training time).
IN_MEMORY_BYTES = 256 * 2**20
#: What an item reads from a shard.
ITEM_ARRAYS = ("event_frame", "depth", "valid", "meta/index", "meta/object_distance")


def check_flips(manifest: dict, augment: AugmentConfig, root: Path) -> None:
    """Refuse a flip that mirrors the dataset's projector baseline (see the module docstring)."""
    bx, by, _ = manifest.get("recipe", {}).get("rig", {}).get("baseline", (0.0, 0.0, 0.0))
    for flip, along, axis in (("hflip", bx, "x"), ("vflip", by, "y")):
        if getattr(augment, flip) and along != 0:
            raise OptisimError(f"{root}: {flip} mirrors the projector's baseline ({along:g} m along {axis}), "
                               f"which reverses its parallax; set {flip} = false")


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentation of event frames (crops are set apart, per dataset)."""

    hflip: bool = False
    """Mirror left-right with probability 1/2. Valid only for masks symmetric about the
    vertical axis (open, pinhole, W): the mirrored frame must be what the mask would see."""
    vflip: bool = False
    """Mirror top-bottom with probability 1/2. Valid only for masks symmetric about the
    horizontal axis (open, pinhole); for the W mask this would swap front and back focus."""
    gain: tuple[float, float] = (0.7, 1.4)
    """Range of a log-uniform factor multiplying every count of a frame: the event rate
    follows speed x accumulation time (Remark 2), which varies between captures.
    ``[1.0, 1.0]`` turns it off."""
    poisson: bool = False
    """Resample each (scaled) count as a Poisson variate: the shot noise of event
    generation. Composed and rendered frames are whole counts already, and their shot
    noise is the emulator's: resampling would add it a second time."""
    background_rate: float = 0.001
    """Mean number of noise events added per pixel (Poisson): leak and shot-noise
    events that fire with no dot edge. 0 turns it off."""

    def __post_init__(self) -> None:
        lo, hi = self.gain
        require(0 < lo <= hi, "gain", f"must be [low, high] with 0 < low <= high, got {list(self.gain)}")
        require(0 <= self.background_rate < 1, "background_rate",
                f"must be a rate of events per pixel in [0, 1), got {self.background_rate}")

    @classmethod
    def off(cls) -> AugmentConfig:
        """No augmentation at all: items are the shards' samples exactly."""
        return cls(hflip=False, vflip=False, gain=(1.0, 1.0), poisson=False, background_rate=0.0)

    @property
    def is_off(self) -> bool:
        return self == AugmentConfig.off()


# ---------------------------------------------------------------------------------
# The manifest


def trained_range(manifest: dict[str, Any]) -> tuple[float, float] | None:
    """The depths, metres, a composed dataset's layouts span (None for other datasets)."""
    layout = manifest.get("recipe", {}).get("layout")
    if manifest.get("kind") != "composed" or not layout:
        return None
    return float(layout["depth_min"]), float(layout["depth_max"])


def read_manifest(root: str | Path) -> dict[str, Any]:
    """Read and check ``root/manifest.json``; every problem is a one-line OptisimError."""
    root = Path(root)
    if not root.exists():
        raise OptisimError(f"{root}: no such dataset directory")
    if not root.is_dir():
        raise OptisimError(f"{root}: not a directory (expected a dataset directory with manifest.json)")
    path = root / "manifest.json"
    if not path.is_file():
        raise OptisimError(f"{root}: no manifest.json, not a built dataset (build one with 'optisim dataset build')")
    manifest = read_json(path)
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise OptisimError(f"{path}: not an optisim dataset manifest (format {found!r}, expected {MANIFEST_FORMAT!r})")
    shards = manifest.get("shards")
    if manifest.get("complete") is False:  # a build still running, or stopped part-way
        raise OptisimError(f"{root}: the build is incomplete ({len(shards or [])} shards so far); finish it with "
                           "'optisim dataset build RECIPE --out DIR --resume'")
    if not isinstance(shards, list) or not shards:
        raise OptisimError(f"{path}: lists no shards")
    for i, entry in enumerate(shards):
        if not (isinstance(entry, dict) and isinstance(entry.get("file"), str)
                and isinstance(entry.get("samples"), int) and entry["samples"] > 0):
            raise OptisimError(f"{path}: shards[{i}] must have a 'file' name and a positive 'samples' count")
        if not (root / entry["file"]).is_file():
            raise OptisimError(f"{root / entry['file']}: shard listed in the manifest is missing")
    return manifest


def manifest_sha256(root: str | Path) -> str:
    """sha256 of ``manifest.json``, which lists every shard's checksum: the dataset's identity."""
    return sha256_file(Path(root) / "manifest.json")


def samples_sha256(root: str | Path) -> str | None:
    """sha256 of the shards' sample counts and checksums, in order: the samples themselves.

    A dataset taken up with its mask at another path (``dataset build --resume``) gets a new
    manifest, since its recipe names the path, but keeps every shard; this is what stays.
    None where a shard lists no checksum."""
    shards = read_manifest(root)["shards"]
    if any(not isinstance(entry.get("sha256"), str) for entry in shards):
        return None
    return stable_hash([[entry["samples"], entry["sha256"]] for entry in shards])


def split_mask(n: int, split: Literal["train", "val"] | None, val_fraction: float) -> np.ndarray:
    """Which of ``n`` samples (by position in the dataset) belong to ``split``.

    Every sample's side is fixed by a hash of its position alone, so the split does not
    change with the shard layout and grows stably with the dataset.
    """
    if split is None:
        return np.ones(n, dtype=bool)
    # splitmix64 finaliser: a well-mixed, platform-independent hash of the position
    with np.errstate(over="ignore"):
        z = np.arange(n, dtype=np.uint64) + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    in_val = (z >> np.uint64(11)).astype(np.float64) / float(1 << 53) < val_fraction
    return in_val if split == "val" else ~in_val


# ---------------------------------------------------------------------------------
# Augmentation: small pure functions on numpy arrays


def crop_window(rng: np.random.Generator, size: tuple[int, int], crop: tuple[int, int]) -> tuple[int, int]:
    """Top-left corner of a uniformly random ``crop`` window inside an image of ``size``."""
    (h, w), (ch, cw) = size, crop
    return int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))


def perturb_counts(event_frame: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Event-count noise: a log-uniform gain, Poisson resampling and background events."""
    lo, hi = config.gain
    out = event_frame * np.exp(rng.uniform(np.log(lo), np.log(hi))) if hi > lo else event_frame
    if config.poisson:
        out = rng.poisson(np.maximum(out, 0.0)).astype(np.float32)
    if config.background_rate > 0:
        out = out + rng.poisson(config.background_rate, size=out.shape)
    return np.asarray(out, dtype=np.float32)


# ---------------------------------------------------------------------------------
# The dataset


class EventDepthDataset(Dataset):
    """The samples of a built dataset directory, as tensors (see the module docstring).

    Args:
        root: the dataset directory (``manifest.json`` and its shards).
        crop: ``(height, width)`` of a random window cut from every sample, or None for
            whole frames.
        augment: True for :class:`AugmentConfig` defaults, an :class:`AugmentConfig`, or
            False for none.
        seed: seeds crops and augmentation, with the epoch and the sample position.
        split: None for all samples, or ``"train"`` / ``"val"`` for a fixed hold-out of
            about ``val_fraction`` of them (see :func:`split_mask`).
        val_fraction: the share of samples in the ``"val"`` split.

    Example:
        >>> ds = EventDepthDataset("data/w-0.5", crop=(128, 128), augment=True)  # doctest: +SKIP
        >>> item = ds[0]; item["event_frame"].shape, item["depth"].shape      # doctest: +SKIP
        (torch.Size([1, 128, 128]), torch.Size([1, 128, 128]))
    """

    def __init__(self, root: str | Path, *, crop: tuple[int, int] | None = None,
                 augment: bool | AugmentConfig = False, seed: int = 0,
                 split: Literal["train", "val"] | None = None, val_fraction: float = 0.1) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        if split not in (None, "train", "val"):
            raise OptisimError(f"split must be 'train', 'val' or None, got {split!r}")
        if split is not None and not 0 < val_fraction < 1:
            raise OptisimError(f"val_fraction must be in (0, 1) to split a dataset, got {val_fraction}")
        self.augment = AugmentConfig() if augment is True else AugmentConfig.off() if augment is False else augment
        check_flips(self.manifest, self.augment, self.root)
        self.seed = int(seed)
        self.epoch = 0
        self.shards = [self.root / entry["file"] for entry in self.manifest["shards"]]
        counts = np.array([entry["samples"] for entry in self.manifest["shards"]], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(counts)])
        self.positions = np.flatnonzero(split_mask(int(counts.sum()), split, val_fraction))
        if len(self.positions) == 0:
            raise OptisimError(f"{self.root}: the {split!r} split is empty ({int(counts.sum())} samples, "
                               f"val_fraction {val_fraction})")
        self.frame_shape, sample_bytes = self._peek_layout(self.shards[0])
        self.in_memory = int(counts.sum()) * sample_bytes <= IN_MEMORY_BYTES
        if crop is not None:
            ch, cw = (int(v) for v in crop)
            h, w = self.frame_shape[1:]
            if not (0 < ch <= h and 0 < cw <= w):
                raise OptisimError(f"crop {ch}x{cw} does not fit the dataset's {h}x{w} frames")
            crop = (ch, cw)
        self.crop = crop
        self._files: dict[int, Any] = {}
        self._pid: int | None = None

    @staticmethod
    def _peek_layout(path: Path) -> tuple[tuple[int, int, int], int]:
        """(C, H, W) of a shard's event frames and the bytes of one sample's arrays; the
        file is closed again at once."""
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("format") != SHARD_FORMAT:
                    raise OptisimError(f"{path}: not an optisim shard (format {f.attrs.get('format')!r})")
                sample_bytes = sum(int(np.prod(f[name].shape[1:])) * f[name].dtype.itemsize
                                   for name in ITEM_ARRAYS if name in f)
                return tuple(int(v) for v in f["event_frame"].shape[1:]), sample_bytes  # type: ignore[return-value]
        except OSError as err:
            raise OptisimError(f"{path}: not a readable HDF5 shard ({err})") from None
        except KeyError:
            raise OptisimError(f"{path}: has no event_frame dataset") from None

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose crops and noise the items get (before the loader starts)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.positions)

    def locate(self, i: int) -> tuple[int, int, int]:
        """(global position, shard number, row within the shard) of item ``i``."""
        position = int(self.positions[i])
        shard = int(np.searchsorted(self._starts, position, side="right") - 1)
        return position, shard, position - int(self._starts[shard])

    def _file(self, shard: int) -> Any:
        if self._pid != os.getpid():  # a forked worker must not reuse its parent's handles
            self._files, self._pid = {}, os.getpid()
        if shard not in self._files:
            f = h5py.File(self.shards[shard], "r")
            held, listed = len(f["event_frame"]), int(self._starts[shard + 1] - self._starts[shard])
            if held != listed:
                f.close()
                raise OptisimError(f"{self.shards[shard]}: holds {held} samples, the manifest lists {listed}")
            if self.in_memory:
                with f:
                    f = {name: f[name][()] for name in ITEM_ARRAYS}
            self._files[shard] = f
        return self._files[shard]

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_files"], state["_pid"] = {}, None  # open files do not pickle (spawned workers)
        return state

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self):
            raise IndexError(f"item {i} out of range for {len(self)} samples")
        position, shard, row = self.locate(i)
        f = self._file(shard)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch, position]))
        if self.crop is not None:
            top, left = crop_window(rng, self.frame_shape[1:], self.crop)
            window = np.s_[top:top + self.crop[0], left:left + self.crop[1]]
        else:
            window = np.s_[:, :]
        event_frame = f["event_frame"][(row, slice(None), *window)]
        depth = f["depth"][(row, *window)]
        valid = f["valid"][(row, *window)].astype(bool)
        if self.augment.hflip and rng.random() < 0.5:
            event_frame, depth, valid = event_frame[..., ::-1], depth[..., ::-1], valid[..., ::-1]
        if self.augment.vflip and rng.random() < 0.5:
            event_frame, depth, valid = event_frame[..., ::-1, :], depth[..., ::-1, :], valid[..., ::-1, :]
        if not self.augment.is_off:
            event_frame = perturb_counts(event_frame, rng, self.augment)
        return {
            "event_frame": torch.from_numpy(np.ascontiguousarray(event_frame, dtype=np.float32)),
            "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None],
            "valid": torch.from_numpy(np.ascontiguousarray(valid))[None],
            "index": torch.tensor(int(f["meta/index"][row]), dtype=torch.int64),
            "object_distance": torch.tensor(float(f["meta/object_distance"][row]), dtype=torch.float32),
        }

    def depth_arrays(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Yield ``(depth, valid)`` of every item's whole frame, in order, unaugmented.

        For statistics over the ground truth (the mean training depth) without reading
        the event frames. Uses its own short-lived file handles, so the process holds
        no open file afterwards (safe to fork workers next).
        """
        rows = [self.locate(i)[1:] for i in range(len(self))]
        for shard in sorted({s for s, _ in rows}):
            with h5py.File(self.shards[shard], "r") as f:
                for s, row in rows:
                    if s == shard:
                        yield f["depth"][row], f["valid"][row].astype(bool)
