"""ONNX export of a trained network for an embedded runtime (TensorRT, onnxruntime).

The graph takes raw event counts ``event_frame`` (batch, C, height, width) float32, with
batch, height and width dynamic, and returns ``depth`` (batch, 1, height, width) in
metres: the log1p normalisation and the bounded output are inside it. The export is
checked against torch with onnxruntime before the file is put in place.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..config import to_dict
from ..errors import OptisimError
from ..io import atomic_path
from .checkpoint import load_trained_model
from .model import DepthNet

#: Largest |onnxruntime - torch| accepted, metres.
PARITY_TOLERANCE = 1e-4
OPSET = 18


@dataclasses.dataclass(frozen=True)
class OnnxExport:
    """What :func:`export_onnx` wrote and how closely it matches torch."""

    path: Path
    """The ONNX file."""
    max_abs_diff: float
    """Largest |onnxruntime - torch| depth over the checked inputs, metres."""
    checked_shapes: tuple[tuple[int, ...], ...]
    """Input shapes the parity was checked at (different batch and frame sizes)."""


def parity_inputs(channels: int, seed: int = 0) -> list[np.ndarray]:
    """Event frames of Poisson counts at two batch sizes and frame sizes (one odd)."""
    rng = np.random.default_rng(seed)
    return [rng.poisson(0.5, size=shape).astype(np.float32)
            for shape in [(1, channels, 180, 320), (2, channels, 45, 77)]]


def onnx_max_abs_diff(onnx_path: Path, model: DepthNet, inputs: list[np.ndarray]) -> float:
    """Largest |onnxruntime - torch| output of ``model`` over ``inputs``."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    worst = 0.0
    with torch.no_grad():
        for x in inputs:
            ours = model(torch.from_numpy(x)).numpy()
            theirs = session.run(["depth"], {"event_frame": x})[0]
            if theirs.shape != ours.shape:
                raise OptisimError(f"ONNX output shape {theirs.shape} differs from torch's {ours.shape}")
            worst = max(worst, float(np.abs(theirs - ours).max()))
    return worst


def export_onnx(run_dir: str | Path, path: str | Path) -> OnnxExport:
    """Export the run's network to ``path`` (ONNX, opset 18, one self-contained file).

    Raises:
        OptisimError: the run cannot be read, onnxscript is missing, or onnxruntime's
            output differs from torch's by more than :data:`PARITY_TOLERANCE`.
    """
    path = Path(path)
    if path.suffix != ".onnx":
        raise OptisimError(f"{path}: the ONNX file name must end in .onnx")
    model, _, record = load_trained_model(run_dir, "cpu")
    return export_model(model, path, {"config_hash": record["config_hash"]})


def export_model(model: DepthNet, path: Path, metadata: dict[str, str] | None = None) -> OnnxExport:
    """Export ``model`` (on the CPU, in eval mode) to ``path``, checked against torch."""
    import onnx

    try:
        import onnxscript  # noqa: F401  (torch's ONNX exporter needs it)
    except ImportError:
        raise OptisimError("ONNX export needs the onnxscript package: pip install onnxscript") from None
    model = model.cpu().eval()
    config = model.config
    inputs = parity_inputs(config.in_channels)
    # traced at batch 2 (torch.export specialises sizes of 1); sizes of 1 still run
    batch, height, width = (torch.export.Dim(name, min=1) for name in ("batch", "height", "width"))
    with atomic_path(path) as tmp:
        with _quiet_exporter():
            program = torch.onnx.export(
                model, (torch.from_numpy(inputs[1]),), dynamo=True, opset_version=OPSET, external_data=False,
                input_names=["event_frame"], output_names=["depth"], verbose=False,
                dynamic_shapes={"event_frame": {0: batch, 2: height, 3: width}},
            )
            program.save(str(tmp), external_data=False)
        proto = onnx.load(str(tmp))
        for key, value in {
            "producer": f"optisim {__version__}",
            "model_config": json.dumps(to_dict(config)),
            "input": "event_frame: (batch, channels, height, width) float32 events per pixel",
            "output": f"depth: (batch, 1, height, width) float32 metres in [{config.min_depth}, {config.max_depth}]",
            **(metadata or {}),
        }.items():
            proto.metadata_props.add(key=key, value=value)
        onnx.save(proto, str(tmp))
        worst = onnx_max_abs_diff(tmp, model, inputs)
        if not worst < PARITY_TOLERANCE:
            raise OptisimError(f"{path}: ONNX export differs from torch by {worst:.3g} m "
                               f"(tolerance {PARITY_TOLERANCE:g}); not written")
    return OnnxExport(path, worst, tuple(x.shape for x in inputs))


@contextlib.contextmanager
def _quiet_exporter():
    """Silence the exporter's progress prints and its notes on unrelated torchvision ops."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch-internal deprecations
            yield
    finally:
        logger.setLevel(level)
