"""Deploy: a controller or a model's parts as ONNX, TorchScript, a pure-numpy file or C."""

from .c_build import CController, compile_controller
from .formats import FORMATS, OnnxController, export_controller, export_model_parts
from .graph import ControllerGraph
from .graph_multi import MultiControllerGraph
from .numpy_mpc import NumpyMPCController, export_mpc_numpy
from .numpy_runtime import NumpyController, NumpyModel

__all__ = [
    "FORMATS",
    "CController",
    "ControllerGraph",
    "MultiControllerGraph",
    "NumpyController",
    "NumpyMPCController",
    "NumpyModel",
    "OnnxController",
    "compile_controller",
    "export_controller",
    "export_model_parts",
    "export_mpc_numpy",
]
