"""Argument types and the options several commands share (``--threads``, ``--force``, ...)."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable

import numpy as np

__all__ = [
    "FlinnArgumentParser",
    "add_design",
    "add_device",
    "add_force",
    "add_model",
    "add_plant",
    "add_poles",
    "add_results",
    "add_threads",
    "add_u_limit",
    "finish_parser",
    "finite_float",
    "input_limit",
    "limit_bound",
    "nonnegative_float",
    "positive_float",
    "positive_int",
    "seed",
    "u_limit_for",
]

_FLOAT32_MAX = float(np.finfo(np.float32).max)


def positive_int(text: str) -> int:
    """An integer of at least 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def seed(text: str) -> int:
    """A seed: an integer from 0 to 2**63 - 1."""
    value = int(text)
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**63 - 1, got {text}")
    return value


def finite_float(text: str) -> float:
    """A number, neither NaN nor infinite."""
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def positive_float(text: str) -> float:
    """A finite number above 0."""
    value = float(text)
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite positive number, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number of at least 0."""
    value = float(text)
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be zero or a finite positive number, got {text}")
    return value


def input_limit(text: str) -> float:
    """``--u-limit``: positive, and within float32 (the model's inputs are float32)."""
    value = positive_float(text)
    if value > _FLOAT32_MAX:
        raise argparse.ArgumentTypeError(f"must be at most {_FLOAT32_MAX:.4g}, got {text}")
    return value


def limit_bound(text: str) -> float:
    """One bound of ``--u-limit LO HI``: finite, and within float32 in size."""
    value = finite_float(text)
    if abs(value) > _FLOAT32_MAX:
        raise argparse.ArgumentTypeError(f"must be at most {_FLOAT32_MAX:.4g}, got {text}")
    return value


# argparse names the type in "invalid <name> value: 'x'" (for text that is no number at all):
# keep the names these messages have always shown.
for _type in (
    positive_int,
    seed,
    finite_float,
    positive_float,
    nonnegative_float,
    input_limit,
):
    _type.__name__ = f"_{_type.__name__}"
del _type
# --u-limit's values go through limit_bound: its message for "abc" stays as before.
limit_bound.__name__ = "_input_limit"


class FlinnArgumentParser(argparse.ArgumentParser):
    """argparse that takes ``-1e9`` and ``-inf`` as values (its own rule knows only ``-1``
    and ``-1.5``), so every numeric list option accepts negative numbers."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(
            r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-inf(inity)?$", re.IGNORECASE
        )


def finish_parser(
    p: argparse.ArgumentParser,
    handler: Callable[[argparse.Namespace], int],
    *,
    force: bool = False,
    device: bool = False,
) -> None:
    """The options a command ends with, ``--force`` or ``--device`` where it takes one, then
    ``--threads``; and ``handler``, the command's ``run``."""
    if force:
        add_force(p)
    if device:
        add_device(p)
    add_threads(p)
    p.set_defaults(handler=handler)


def add_threads(p: argparse.ArgumentParser) -> None:
    """``--threads N``: torch's thread count (every command has it)."""
    p.add_argument(
        "--threads", type=positive_int, help="torch threads (default: $FLINN_THREADS or 1)"
    )


def add_force(p: argparse.ArgumentParser) -> None:
    """``--force``: replace an output file that exists."""
    p.add_argument(
        "--force", action="store_true", help="replace an output file that already exists"
    )


def add_device(p: argparse.ArgumentParser) -> None:
    """``--device``: auto, cpu or cuda[:N]."""
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu or cuda[:N]")


def add_results(p: argparse.ArgumentParser) -> None:
    """``--horizons``, ``--json`` and ``--force`` of the commands that report errors."""
    p.add_argument(
        "--horizons",
        type=positive_float,
        nargs="+",
        default=None,
        metavar="SECONDS",
        help="default: 0.1 0.5 1 2 (those within the data)",
    )
    p.add_argument("--json", help="write the results as JSON to this file")
    add_force(p)


def add_plant(p: argparse.ArgumentParser, system_help: str) -> None:
    """``--system NAME`` or ``--plant SPEC``, one of them required (collect, control)."""
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--system", help=system_help)
    where.add_argument(
        "--plant",
        metavar="SPEC",
        help="any plant: gymnasium:ENV_ID (e.g. gymnasium:Pendulum-v1), path/to/file.py:NAME "
        "(a class or factory of a plant), or system:NAME",
    )


def add_model(p: argparse.ArgumentParser) -> None:
    """``--model RUN``: the trained model a command uses (required)."""
    p.add_argument("--model", required=True, help="run folder or .safetensors checkpoint")


def add_poles(
    p: argparse.ArgumentParser | argparse._MutuallyExclusiveGroup,
    text: str = "n continuous-time poles, 1/s",
) -> None:
    """``--poles S ...``: continuous-time poles in 1/s (checked by ``design.stable_poles``)."""
    p.add_argument("--poles", type=finite_float, nargs="+", metavar="S", help=text)


def add_design(p: argparse.ArgumentParser, poles_text: str, lqr_text: str, x_eq_text: str) -> None:
    """A controller's design: ``--poles S ...`` or ``--lqr W ...`` (at most one of them), and
    the equilibrium ``--x-eq X ...`` it holds."""
    design = p.add_mutually_exclusive_group()
    add_poles(design, poles_text)
    design.add_argument("--lqr", type=finite_float, nargs="+", metavar="W", help=lqr_text)
    p.add_argument("--x-eq", type=finite_float, nargs="+", metavar="X", help=x_eq_text)


class _InputLimit(argparse.Action):
    """``--u-limit L`` (a positive float: ``|u| <= L``) or ``--u-limit LO HI`` (a pair
    ``(lo, hi)``, ``lo < hi``), each on every input."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # noqa: ANN001
        if len(values) == 1:
            try:
                value = input_limit(repr(values[0]))
            except argparse.ArgumentTypeError as exc:
                raise argparse.ArgumentError(self, str(exc)) from None
        elif len(values) == 2 and values[0] < values[1]:
            value = (float(values[0]), float(values[1]))
        else:
            raise argparse.ArgumentError(
                self, f"give L (|u| <= L) or LO HI with LO < HI, got {' '.join(map(str, values))}"
            )
        setattr(namespace, self.dest, value)


def add_u_limit(p: argparse.ArgumentParser) -> None:
    """``--u-limit``: a controller's input limit, ``L`` or ``LO HI`` (see :func:`u_limit_for`)."""
    p.add_argument(
        "--u-limit",
        type=limit_bound,
        nargs="+",
        action=_InputLimit,
        default=None,
        metavar="L",
        help="input limit on every input: L for |u| <= L, or LO HI (a pump's 0 2, say) "
        "(default: the model's training input range)",
    )


def u_limit_for(given: float | tuple[float, float] | None, m: int) -> object:
    """``--u-limit`` as a controller's ``u_limit`` for ``m`` inputs: ``L`` as it is, ``(lo,
    hi)`` as it is for one input and as ``(2, m)`` bounds for several."""
    if isinstance(given, tuple) and m > 1:
        return np.repeat(np.asarray(given, dtype=np.float64)[:, None], m, axis=1)
    return given
