"""Deploy: a controller or a model's parts as ONNX, TorchScript, a pure-numpy file or C."""

import warnings
from typing import Any

from .c_build import CController, compile_controller
from .formats import FORMATS, OnnxController, export_controller, export_model_parts
from .graph import ControllerGraph
from .numpy_runtime import NumpyController, NumpyModel

__all__ = [
    "FORMATS",
    "CController",
    "ControllerGraph",
    "NumpyController",
    "NumpyModel",
    "OnnxController",
    "compile_controller",
    "export_controller",
    "export_model_parts",
]


def __getattr__(name: str) -> Any:
    # The m-input graph was its own class before one graph took every number of inputs.
    if name == "MultiControllerGraph":
        warnings.warn(
            "flinn.export.MultiControllerGraph is ControllerGraph, which takes any number of "
            "inputs; use ControllerGraph",
            DeprecationWarning,
            stacklevel=2,
        )
        return ControllerGraph
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
