"""The compact depth network: model, training loop, metrics, evaluation and ONNX export.

The Python API the demo and the benchmark use:

- :func:`train_model` (:mod:`.loop`): config + dataset directory -> run directory;
- :func:`evaluate` (:mod:`.evaluate`): run + dataset -> metrics (and ``metrics.json``, plots);
- :func:`export_onnx` (:mod:`.export`): run -> ONNX file checked against torch.
"""

from .config import DataConfig, ModelConfig, OptimConfig, TrainConfig, load_train_config
from .evaluate import evaluate
from .export import OnnxExport, export_onnx
from .loop import train_model
from .model import DepthNet

__all__ = ["DataConfig", "DepthNet", "ModelConfig", "OnnxExport", "OptimConfig", "TrainConfig", "evaluate",
           "export_onnx", "load_train_config", "train_model"]
