"""flinn: learn feedback linearizations of unknown control-affine systems from data."""

__version__ = "0.1.0"

from .systems import (  # noqa: E402
    C1,
    C2,
    C3,
    ControlAffineSystem,
    FunctionSystem,
    get_system,
    register_system,
)

__all__ = [
    "C1",
    "C2",
    "C3",
    "ControlAffineSystem",
    "FunctionSystem",
    "__version__",
    "get_system",
    "register_system",
]
