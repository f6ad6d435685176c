"""Deploy: a controller or a model's parts as ONNX, TorchScript or a pure-numpy file."""

from .formats import FORMATS, OnnxController, export_controller, export_model_parts
from .graph import ControllerGraph
from .graph_multi import MultiControllerGraph
from .numpy_runtime import NumpyController, NumpyModel

__all__ = [
    "FORMATS",
    "ControllerGraph",
    "MultiControllerGraph",
    "NumpyController",
    "NumpyModel",
    "OnnxController",
    "export_controller",
    "export_model_parts",
]
