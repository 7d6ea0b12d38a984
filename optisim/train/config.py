"""Training configuration: frozen dataclasses loaded from a TOML recipe (``train/*.toml``).

Example:
    >>> cfg = from_dict(TrainConfig, {"epochs": 3, "model": {"widths": [8, 16]}})
    >>> cfg.epochs, cfg.model.widths, cfg.model.max_depth
    (3, (8, 16), 3.0)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

from ..config import apply_overrides, from_dict, library_file, load_toml, require, to_dict
from ..factory.dataset import AugmentConfig
from ..io import stable_hash


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The encoder-decoder CNN from event frame to metric depth (:class:`~optisim.train.model.DepthNet`)."""

    in_channels: int = 1
    """Channels of the event frame (1: both polarities counted alike, as in the paper)."""
    widths: tuple[int, ...] = (16, 32, 64, 128, 192)
    """Feature channels per level of the U-Net, full resolution first; each further level
    halves the resolution, so 5 levels see a receptive field of about 200 px."""
    convs_per_level: int = 2
    """3x3 convolutions (each with batch norm and ReLU) in every encoder and decoder block."""
    stem_stride: Literal[1, 2] = 1
    """2 runs the whole U-Net at half resolution (a strided first convolution, the depth
    map upsampled bilinearly at the end): a quarter of the compute, for full-resolution
    frames whose dots are 8-60 px wide and lose little; 1 keeps every pixel."""
    min_depth: float = 0.3
    """Smallest depth the network can output, metres (the output is a sigmoid scaled to
    [min_depth, max_depth], never an unbounded regression)."""
    max_depth: float = 3.0
    """Largest depth the network can output, metres."""
    count_scale: float = 1.0
    """Input normalisation log1p(count / count_scale), built into the model (and so into
    the ONNX export): tames the heavy tail of event counts while keeping 0 at 0."""

    def __post_init__(self) -> None:
        require(self.in_channels > 0, "in_channels", f"must be positive, got {self.in_channels}")
        require(len(self.widths) >= 1 and all(w > 0 for w in self.widths), "widths",
                f"must be one or more positive channel counts, got {list(self.widths)}")
        require(self.convs_per_level >= 1, "convs_per_level", f"must be at least 1, got {self.convs_per_level}")
        require(0 < self.min_depth < self.max_depth, "max_depth",
                f"must exceed min_depth > 0, got [{self.min_depth}, {self.max_depth}]")
        require(self.count_scale > 0, "count_scale", f"must be positive, got {self.count_scale}")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """How samples are drawn from the dataset during training."""

    crop: tuple[int, ...] = ()
    """[height, width] of the random window cut from each sample for training, or [] for
    whole frames. It must span a few dot spacings (the context the network needs)."""
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)
    """Event-count noise and opt-in flips (see :class:`~optisim.factory.dataset.AugmentConfig`)."""
    val_fraction: float = 0.0
    """Share of the training directory held out for a validation loss per epoch when no
    separate ``--val`` directory is given; 0 for none."""
    num_workers: int = 0
    """DataLoader worker processes (0 reads in the training process). Results do not
    depend on it: every item is a pure function of (seed, epoch, sample)."""

    def __post_init__(self) -> None:
        require(len(self.crop) in (0, 2) and all(v > 0 for v in self.crop), "crop",
                f"must be [height, width] of positive pixels or [], got {list(self.crop)}")
        require(0 <= self.val_fraction < 1, "val_fraction", f"must be in [0, 1), got {self.val_fraction}")
        require(self.num_workers >= 0, "num_workers", f"must be 0 or more, got {self.num_workers}")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Adam with a learning-rate schedule."""

    lr: float = 1e-3
    """Peak learning rate."""
    weight_decay: float = 0.0
    """Decoupled weight decay (AdamW); 0 is plain Adam."""
    schedule: Literal["cosine", "constant"] = "cosine"
    """``cosine``: linear warm-up then cosine decay to ``final_lr_fraction`` x lr over the
    run; ``constant``: warm-up then lr."""
    warmup_fraction: float = 0.05
    """Share of all steps spent warming up linearly from 0."""
    final_lr_fraction: float = 0.01
    """The cosine schedule's last learning rate as a fraction of ``lr``."""
    grad_clip: float = 1.0
    """Clip the global gradient norm to this; 0 turns clipping off."""

    def __post_init__(self) -> None:
        require(self.lr > 0, "lr", f"must be positive, got {self.lr}")
        require(self.weight_decay >= 0, "weight_decay", f"must be 0 or more, got {self.weight_decay}")
        require(0 <= self.warmup_fraction < 1, "warmup_fraction", f"must be in [0, 1), got {self.warmup_fraction}")
        require(0 <= self.final_lr_fraction <= 1, "final_lr_fraction",
                f"must be in [0, 1], got {self.final_lr_fraction}")
        require(self.grad_clip >= 0, "grad_clip", f"must be 0 or more, got {self.grad_clip}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training recipe: model, data, optimiser and run length."""

    seed: int = 0
    """Seeds the weights, the sample order, crops and augmentation."""
    epochs: int = 30
    """Passes over the training set."""
    batch_size: int = 8
    """Samples per optimiser step."""
    amp: bool = True
    """Mixed precision (bfloat16 autocast) on CUDA; ignored on the CPU, which trains in float32."""
    bn_batches: int = 50
    """Training batches over which batch-norm statistics are re-estimated with the final
    weights (0 keeps the running averages, which trail the weights): after the last epoch,
    and after every epoch where a validation loss reads them. Estimated from a few batches
    they are noisy: on the medium benchmark, 4 batches of 8 crops in place of a pass over
    the 400 samples cost the W 0.8 cm on the box (README, Results)."""
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    """The network."""
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    """Sampling and augmentation."""
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    """Optimiser and schedule."""

    def __post_init__(self) -> None:
        require(self.epochs >= 1, "epochs", f"must be at least 1, got {self.epochs}")
        require(self.batch_size >= 1, "batch_size", f"must be at least 1, got {self.batch_size}")
        require(self.bn_batches >= 0, "bn_batches", f"must be 0 or more, got {self.bn_batches}")

    @property
    def hash(self) -> str:
        """Stable hash of the resolved config."""
        return stable_hash(to_dict(self))


#: The repository's training recipes; a bare name like "quick" means one of these.
TRAIN_DIR = Path(__file__).resolve().parents[2] / "train"


def load_train_config(path: str | Path, overrides: list[str] | None = None) -> TrainConfig:
    """Read a training recipe (a built-in name or a TOML file), apply ``--set key=value``
    overrides, and check it."""
    return from_dict(TrainConfig, apply_overrides(load_toml(library_file(path, TRAIN_DIR, "training recipe")),
                                                  overrides or []))
