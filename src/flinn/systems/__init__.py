"""Control-affine systems: the interface, the paper's C1-C3, and a name registry."""

from .base import ControlAffineSystem, ExperimentDefaults, FunctionSystem
from .multi_input import MixedChains, TwoLinkArm
from .paper import C1, C2, C3
from .registry import (
    SYSTEMS,
    get_system,
    is_multi_input,
    register_system,
    system_names,
)

__all__ = [
    "C1",
    "C2",
    "C3",
    "SYSTEMS",
    "ControlAffineSystem",
    "ExperimentDefaults",
    "FunctionSystem",
    "MixedChains",
    "TwoLinkArm",
    "get_system",
    "is_multi_input",
    "register_system",
    "system_names",
]
