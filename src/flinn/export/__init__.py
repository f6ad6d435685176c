"""Deploy: a controller or a model's parts as ONNX, TorchScript or a pure-numpy file."""

from .formats import FORMATS, OnnxController, export_controller, export_model_parts
from .graph import ControllerGraph
from .numpy_runtime import NumpyController, NumpyModel

__all__ = [
    "FORMATS",
    "ControllerGraph",
    "NumpyController",
    "NumpyModel",
    "OnnxController",
    "export_controller",
    "export_model_parts",
]
