"""Run directories and their checkpoints, in safetensors (no pickle is ever loaded).

A run directory holds:

========================  ==========================================================
file                      contents
========================  ==========================================================
``config.json``           the resolved :class:`~optisim.train.config.TrainConfig`
``run.json``              the training (and validation) data: path, manifest sha256,
                          sample count; the training set's mean valid depth
``checkpoint.safetensors``  after every epoch: model weights and buffers, Adam state,
                          torch RNG states; metadata: epoch, step, model config
``train_log.csv``         per epoch: steps, learning rate, train and validation L1
``loss_curve.png``        the same, plotted
========================  ==========================================================

Every file is replaced atomically, so an interrupted run resumes from its last
complete epoch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
import safetensors.torch
from safetensors import SafetensorError, safe_open

from ..config import from_dict, to_dict
from ..errors import OptisimError
from ..io import atomic_path, read_json
from .config import TrainConfig
from .model import DepthNet

CHECKPOINT_FORMAT = "optisim-checkpoint/1"
RUN_FORMAT = "optisim-run/1"
CHECKPOINT = "checkpoint.safetensors"
CONFIG = "config.json"
RUN = "run.json"


def differences(recorded: Any, given: Any, prefix: str = "") -> list[str]:
    """``key: recorded -> given`` for every leaf where two plain config dicts differ."""
    if isinstance(recorded, dict) and isinstance(given, dict):
        out = []
        for key in sorted(set(recorded) | set(given)):
            out += differences(recorded.get(key), given.get(key), f"{prefix}{key}.")
        return out
    return [] if recorded == given else [f"{prefix.rstrip('.')}: {json.dumps(recorded)} -> {json.dumps(given)}"]


def save_checkpoint(path: Path, model: DepthNet, optimizer: torch.optim.Optimizer, *, epoch: int, step: int) -> None:
    """Write the full training state after ``epoch`` completed epochs (``step`` steps)."""
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    opt = optimizer.state_dict()
    for index, state in opt["state"].items():
        for key, value in state.items():
            tensors[f"optimizer.{index}.{key}"] = value.detach().cpu().contiguous()
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available():
        for i, state in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng.cuda.{i}"] = state
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "epoch": str(epoch),
        "step": str(step),
        "model_config": json.dumps(to_dict(model.config)),
        "optimizer_groups": json.dumps(opt["param_groups"]),
    }
    with atomic_path(path) as tmp:  # bytes, so the file gets the usual permissions (umask)
        tmp.write_bytes(safetensors.torch.save(tensors, metadata=metadata))


def _open(path: Path) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    if not path.is_file():
        raise OptisimError(f"{path}: no such checkpoint")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            tensors = {key: f.get_tensor(key) for key in f.keys()}
    except (SafetensorError, OSError) as err:
        raise OptisimError(f"{path}: not a readable safetensors checkpoint ({err})") from None
    if metadata.get("format") != CHECKPOINT_FORMAT:
        raise OptisimError(f"{path}: not an optisim checkpoint (format {metadata.get('format')!r})")
    return metadata, tensors


def load_checkpoint(path: Path, model: DepthNet, optimizer: torch.optim.Optimizer | None = None) -> dict[str, Any]:
    """Restore ``model`` (and ``optimizer`` and the RNG states) from ``path``.

    A checkpoint made by a model of another configuration is refused with one line
    naming what differs. Returns ``{"epoch": ..., "step": ...}``.
    """
    metadata, tensors = _open(path)
    diff = differences(json.loads(metadata["model_config"]), to_dict(model.config))
    if diff:
        raise OptisimError(f"{path}: checkpoint of a different model ({'; '.join(diff)}), refusing to load it")
    prefix = "model."
    model.load_state_dict({k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)})
    if optimizer is not None:
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith("optimizer."):
                _, index, name = key.split(".", 2)
                state.setdefault(int(index), {})[name] = value
        optimizer.load_state_dict({"state": state, "param_groups": json.loads(metadata["optimizer_groups"])})
        torch.set_rng_state(tensors["rng.torch"])
        cuda = [tensors[k] for k in sorted(tensors) if k.startswith("rng.cuda.")]
        if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda)
    return {"epoch": int(metadata["epoch"]), "step": int(metadata["step"])}


def read_run(run_dir: str | Path) -> tuple[TrainConfig, dict[str, Any]]:
    """The config and record of a run directory (one-line errors if it is not one)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise OptisimError(f"{run_dir}: no such run directory")
    if not (run_dir / CONFIG).is_file() or not (run_dir / RUN).is_file():
        raise OptisimError(f"{run_dir}: not a training run (no {CONFIG} / {RUN}; train one with 'optisim train')")
    record = read_json(run_dir / RUN)
    if not isinstance(record, dict) or record.get("format") != RUN_FORMAT:
        raise OptisimError(f"{run_dir / RUN}: not an optisim run record")
    return from_dict(TrainConfig, read_json(run_dir / CONFIG), "config.json: "), record


def load_trained_model(run_dir: str | Path, device: str | torch.device = "cpu") -> tuple[DepthNet, TrainConfig, dict]:
    """The network of a run at its last checkpoint, in eval mode, with its config and record."""
    run_dir = Path(run_dir)
    config, record = read_run(run_dir)
    model = DepthNet(config.model)
    load_checkpoint(run_dir / CHECKPOINT, model)
    return model.to(device).eval(), config, record
