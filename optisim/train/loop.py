"""Training the depth network: L1 on valid pixels, Adam with a schedule, resumable runs.

A run is a pure function of (config, dataset): the weights are seeded, the sample order
and every crop and noise draw are functions of (seed, epoch, sample), and a resumed run
restores model, optimiser, schedule position and RNG states, so on the CPU it continues
bit-identically from its last checkpoint.
"""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..config import to_dict
from ..errors import OptisimError
from ..factory.dataset import EventDepthDataset, manifest_sha256, samples_sha256, trained_range
from ..io import atomic_path, ensure_writable_dir, read_json, write_json
from ..progress import progress as progress_bar
from .checkpoint import CHECKPOINT, CONFIG, RUN, RUN_FORMAT, differences, load_checkpoint, save_checkpoint
from .config import OptimConfig, TrainConfig
from .model import DepthNet, count_parameters
from .plots import plot_loss_curve

LOG = "train_log.csv"
LOG_FIELDS = ["epoch", "steps", "lr", "train_l1_m", "val_l1_m", "seconds"]
#: Seconds between redraws of the loss curve during a run (the CSV log is written every
#: epoch; drawing costs about half a second, much of a short epoch's time).
PLOT_INTERVAL_S = 60.0


def resolve_device(name: str | None) -> torch.device:
    """``cuda`` or ``cpu`` as asked; None picks CUDA when it works, else the CPU."""
    if name is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda"):
        raise OptisimError(f"--device must be cpu or cuda, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise OptisimError("--device cuda: no CUDA device is available to torch on this machine (use --device cpu)")
    return torch.device(name)


def masked_l1(pred: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Mean |pred - depth| over valid pixels with a return (depth > 0), and their number.

    No such pixel gives a zero loss (and no gradient).
    """
    valid = valid & (depth > 0)
    count = int(valid.sum())
    err = torch.where(valid, (pred.float() - depth).abs(), torch.zeros((), device=pred.device))
    return err.sum() / max(count, 1), count


def learning_rate(step: int, total_steps: int, optim: OptimConfig) -> float:
    """The schedule: linear warm-up over ``warmup_fraction`` of the steps, then cosine or flat."""
    warmup = int(round(optim.warmup_fraction * total_steps))
    if step < warmup:
        return optim.lr * (step + 1) / warmup
    if optim.schedule == "constant":
        return optim.lr
    progress = (step - warmup) / max(total_steps - warmup - 1, 1)
    floor = optim.final_lr_fraction
    return optim.lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


def mean_valid_depth(dataset: EventDepthDataset, progress: bool = False) -> float:
    """Mean ground-truth depth over the valid pixels (depth > 0) of every sample, whole frames."""
    total, count = 0.0, 0
    for depth, valid in progress_bar(dataset.depth_arrays(), total=len(dataset), desc="mean depth", unit="sample",
                                     enabled=progress):
        returns = depth[valid & (depth > 0)]
        total += float(returns.sum(dtype=np.float64))
        count += returns.size
    if count == 0:
        raise OptisimError(f"{dataset.root}: no valid depth pixel in the training samples")
    return total / count


def _data_identity(root: Path) -> dict[str, Any]:
    """What :func:`_same_data` compares: the manifest's checksum and the samples'."""
    return {"manifest_sha256": manifest_sha256(root), "samples_sha256": samples_sha256(root)}


def _data_record(dataset: EventDepthDataset) -> dict[str, Any]:
    return {"path": str(dataset.root.resolve()), **_data_identity(dataset.root),
            "recipe_hash": dataset.manifest.get("recipe_hash"), "samples": len(dataset)}


def _same_data(recorded: dict[str, Any], current: dict[str, Any]) -> bool:
    """Whether a run's recorded training data is ``current``: the same samples where both
    records hold their checksum (a dataset whose mask has moved since is the same data, and
    its networks are not trained again), else the same manifest."""
    if recorded.get("samples_sha256") and current.get("samples_sha256"):
        return recorded["samples_sha256"] == current["samples_sha256"]
    return recorded["manifest_sha256"] == current["manifest_sha256"]


def _order(seed: int, epoch: int, n: int) -> list[int]:
    """The sample order of an epoch: a permutation drawn from (seed, epoch)."""
    return np.random.default_rng([seed, epoch]).permutation(n).tolist()


def _loader(dataset: EventDepthDataset, config: TrainConfig, order: list[int] | None) -> DataLoader:
    return DataLoader(dataset, batch_size=config.batch_size, sampler=order, shuffle=False,
                      num_workers=config.data.num_workers, pin_memory=False,
                      generator=torch.Generator().manual_seed(config.seed))


def _run_epoch(model, loader, optimizer, *, device, amp: bool, step: int, total_steps: int, config: TrainConfig,
               desc: str, progress: bool) -> tuple[float, int, float]:
    """One pass of optimisation; returns (pixel-weighted mean L1, steps done, last lr)."""
    model.train()
    total, pixels, lr = 0.0, 0, 0.0
    bar = progress_bar(loader, total=len(loader), desc=desc, unit="batch", enabled=progress)
    for batch in bar:
        lr = learning_rate(step, total_steps, config.optim)
        for group in optimizer.param_groups:
            group["lr"] = lr
        event_frame = batch["event_frame"].to(device)
        depth, valid = batch["depth"].to(device), batch["valid"].to(device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            pred = model(event_frame)
        loss, count = masked_l1(pred, depth, valid)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.optim.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.optim.grad_clip)
        optimizer.step()
        step += 1
        total += float(loss.detach()) * count
        pixels += count
        bar.set_postfix(l1=f"{total / max(pixels, 1):.4f} m", lr=f"{lr:.2e}")
    bar.close()
    return total / max(pixels, 1), step, lr


@torch.no_grad()
def recompute_batch_norm(model: DepthNet, loader: DataLoader, device: torch.device, amp: bool, batches: int) -> None:
    """Re-estimate every batch norm's statistics as a plain average over ``batches`` batches.

    The running averages kept during training trail the weights by some ten steps; while
    the learning rate is high those statistics belong to an older network, and the model
    in eval mode swings from epoch to epoch. Averaging afresh with the final weights
    ("precise batch norm") removes that.
    """
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms or batches <= 0:
        return
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    model.train()
    for k, batch in enumerate(loader):
        if k == batches:
            break
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            model(batch["event_frame"].to(device))
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum


@torch.no_grad()
def validation_l1(model: DepthNet, loader: DataLoader, device: torch.device, amp: bool) -> float:
    """Pixel-weighted mean L1 (metres) of the model over a loader, in eval mode."""
    model.eval()
    total, pixels = 0.0, 0
    for batch in loader:
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            pred = model(batch["event_frame"].to(device))
        loss, count = masked_l1(pred, batch["depth"].to(device), batch["valid"].to(device))
        total += float(loss) * count
        pixels += count
    return total / max(pixels, 1)


def _read_log(path: Path, upto_epoch: int) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [row for row in csv.DictReader(fh) if int(row["epoch"]) <= upto_epoch]


def _write_log(path: Path, rows: list[dict[str, Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=LOG_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_path(path) as tmp:
        tmp.write_text(buffer.getvalue())


def _check_resumable(out_dir: Path, config: TrainConfig, train_record: dict[str, Any]) -> dict[str, Any]:
    """The run record of ``out_dir`` if it can be resumed with ``config`` on this data."""
    if not (out_dir / CHECKPOINT).is_file() or not (out_dir / RUN).is_file():
        raise OptisimError(f"{out_dir}: nothing to resume (no {CHECKPOINT}); drop --resume to start a new run")
    diff = differences(read_json(out_dir / CONFIG), to_dict(config))
    if diff:
        raise OptisimError(f"{out_dir}: the run was started with another config ({'; '.join(diff[:3])}); "
                           "resume with the same recipe and --set values, or train into a new --out")
    record = read_json(out_dir / RUN)
    if not _same_data(record["train_data"], train_record):
        raise OptisimError(f"{out_dir}: the run was trained on another dataset ({record['train_data']['path']}); "
                           "resume it with that --data")
    return record


def can_resume(out_dir: str | Path, config: TrainConfig, data_dir: str | Path) -> bool:
    """Whether ``out_dir`` holds a run of ``config`` on the dataset ``data_dir`` that
    ``train_model(..., resume=True)`` continues (the checks it makes); a finished one
    returns at once."""
    out_dir = Path(out_dir)
    if not all((out_dir / name).is_file() for name in (CHECKPOINT, RUN, CONFIG)):
        return False
    try:
        record = read_json(out_dir / RUN)
        same_data = _same_data(record["train_data"], _data_identity(Path(data_dir)))
        return same_data and not differences(read_json(out_dir / CONFIG), to_dict(config))
    except (OptisimError, OSError, KeyError, TypeError):
        return False


def train_model(config: TrainConfig, data_dir: str | Path, out_dir: str | Path, *, val_dir: str | Path | None = None,
                resume: bool = False, device: str | None = None, progress: bool = True) -> Path:
    """Train a :class:`DepthNet` on a dataset directory; returns the run directory.

    Args:
        config: the training recipe.
        data_dir: a built dataset (``manifest.json`` + shards).
        out_dir: the run directory to create (or, with ``resume``, to continue).
        val_dir: a dataset for a validation loss after every epoch; without it, a
            hold-out of ``config.data.val_fraction`` of ``data_dir`` if that is set.
        resume: continue the run in ``out_dir`` from its last checkpoint.
        device: ``"cpu"``, ``"cuda"`` or None for CUDA when available.
        progress: show a progress bar per epoch.
    """
    out_dir = Path(out_dir)
    dev = resolve_device(device)
    holdout = val_dir is None and config.data.val_fraction > 0
    train_set = EventDepthDataset(data_dir, crop=tuple(config.data.crop) or None, augment=config.data.augment,
                                  seed=config.seed, split="train" if holdout else None,
                                  val_fraction=config.data.val_fraction)
    val_set = (EventDepthDataset(val_dir) if val_dir is not None else
               EventDepthDataset(data_dir, split="val", val_fraction=config.data.val_fraction) if holdout else None)
    for ds in (train_set, val_set):
        if ds is not None and ds.frame_shape[0] != config.model.in_channels:
            raise OptisimError(f"{ds.root}: event frames have {ds.frame_shape[0]} channels but "
                               f"model.in_channels is {config.model.in_channels}")
    span = trained_range(train_set.manifest)
    if span is not None and not config.model.min_depth <= span[0] <= span[1] <= config.model.max_depth:
        raise OptisimError(f"{train_set.root}: the layouts span {span[0]:g}-{span[1]:g} m, outside the network's "
                           f"output range {config.model.min_depth:g}-{config.model.max_depth:g} m; "
                           "set model.min_depth / model.max_depth to cover it")
    train_record = _data_record(train_set)

    if resume:
        record = _check_resumable(out_dir, config, train_record)
    else:
        if (out_dir / CHECKPOINT).exists():  # a run stopped before its first epoch is simply restarted
            raise OptisimError(f"{out_dir}: already holds a training run; pass --resume to continue it "
                               "or choose another --out")
        ensure_writable_dir(out_dir)
        record = {"format": RUN_FORMAT, "config_hash": config.hash,
                  "train_data": {**train_record, "mean_depth_m": mean_valid_depth(train_set, progress)},
                  "val_data": _data_record(val_set) if val_set is not None else None}

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = DepthNet(config.model)
    model.to(dev)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.optim.lr, weight_decay=config.optim.weight_decay)
    start_epoch, step = 0, 0
    if resume:
        state = load_checkpoint(out_dir / CHECKPOINT, model, optimizer)
        start_epoch, step = state["epoch"], state["step"]
    else:
        record["parameters"] = count_parameters(model)
        write_json(out_dir / CONFIG, to_dict(config))
        write_json(out_dir / RUN, record)

    amp = config.amp and dev.type == "cuda"
    steps_per_epoch = math.ceil(len(train_set) / config.batch_size)
    total_steps = steps_per_epoch * config.epochs
    rows = _read_log(out_dir / LOG, start_epoch)
    val_loader = _loader(val_set, config, None) if val_set is not None else None
    plotted = time.perf_counter()
    for epoch in range(start_epoch, config.epochs):
        started = time.perf_counter()
        train_set.set_epoch(epoch)
        loader = _loader(train_set, config, _order(config.seed, epoch, len(train_set)))
        train_l1, step, lr = _run_epoch(model, loader, optimizer, device=dev, amp=amp, step=step,
                                        total_steps=total_steps, config=config,
                                        desc=f"epoch {epoch + 1}/{config.epochs}", progress=progress)
        if val_loader is not None or epoch + 1 == config.epochs:  # only where the statistics are read
            recompute_batch_norm(model, _loader(train_set, config, _order(config.seed, epoch, len(train_set))), dev,
                                 amp, config.bn_batches)
        val_l1 = validation_l1(model, val_loader, dev, amp) if val_loader is not None else None
        rows.append({"epoch": epoch + 1, "steps": step, "lr": f"{lr:.6g}", "train_l1_m": f"{train_l1:.6f}",
                     "val_l1_m": "" if val_l1 is None else f"{val_l1:.6f}",
                     "seconds": f"{time.perf_counter() - started:.2f}"})
        _write_log(out_dir / LOG, rows)
        if epoch + 1 == config.epochs or time.perf_counter() - plotted >= PLOT_INTERVAL_S:
            plot_loss_curve(rows, out_dir / "loss_curve.png")
            plotted = time.perf_counter()
        # last: a run stopped before this line resumes from the previous epoch, whose log rows it keeps
        save_checkpoint(out_dir / CHECKPOINT, model, optimizer, epoch=epoch + 1, step=step)
    return out_dir
