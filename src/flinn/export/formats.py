"""Write a controller (or a model's parts) as ONNX, TorchScript, a self-contained numpy file or
(a controller) C source."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from ..atomic import atomic_write, atomic_write_text
from ..errors import ArgumentError, FlinnError
from .c_source import c_controller_source
from .graph import INPUTS, OUTPUTS, ControllerGraph, GainGraph, controller_constants
from .numpy_runtime import FORMAT, VERSION, VERSION_MULTI, NumpyModel
from .plain_graph import first_line, plain_module

__all__ = [
    "FORMATS",
    "OnnxController",
    "export_controller",
    "export_model_parts",
    "numpy_payload",
    "write_numpy",
]

FORMATS = ("onnx", "torchscript", "numpy", "c")
#: The ONNX signature of the model's parts: inputs x (B, n), z (B, n).
PART_OUTPUTS = ("phi", "phi_inverse", "alpha", "beta", "A", "B")
_OPSET = 18


class _ModelParts(nn.Module):
    """``(x, z) -> (phi(x), phi^{-1}(z), alpha(x), beta(x), A, B)`` of one model."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model
        with torch.no_grad():
            a, b = model.linear.matrices()
            w_inv = torch.linalg.inv(model.inn.linear.weight)
        self.register_buffer("a", a.detach().clone())
        self.register_buffer("b", b.detach().clone())
        self.register_buffer("w_inv", w_inv.detach().clone())
        # The model's beta fills L and U by indexed assignment, which ONNX mangles.
        self.gains = GainGraph(model)

    def _phi_inverse(self, z: Tensor) -> Tensor:
        # The model's inverse solves triangular systems, which ONNX has no operator for; the
        # export multiplies by W^-1 computed once here instead (the same map, to rounding).
        inn = self.model.inn
        y = (z - inn.linear.bias) @ self.w_inv.T
        for block in reversed(inn.blocks):
            y = block.inverse(y)
        return self.model.x_norm.inverse(y)

    def forward(self, x: Tensor, z: Tensor) -> tuple[Tensor, ...]:
        alpha, beta = self.gains(x)
        if self.gains.m == 1:  # one input: alpha and beta (B,), as the model gives them
            alpha, beta = alpha[:, 0], beta[:, 0, 0]
        return self.model.phi(x), self._phi_inverse(z), alpha, beta, self.a, self.b


def _onnx_extra() -> None:
    try:
        import onnx  # noqa: F401
    except ImportError:
        raise FlinnError("ONNX export needs onnx: pip install 'flinn[export]'") from None


def _example(n: int, dtype: torch.dtype, m: int = 1) -> tuple[Tensor, Tensor]:
    # A batch of 2: torch.export specialises a dimension of size 1, the batch must stay free.
    q = torch.zeros(2, dtype=dtype) if m == 1 else torch.zeros(2, m, dtype=dtype)
    return torch.zeros(2, n, dtype=dtype), q


def _write_onnx(module: nn.Module, args: tuple, inputs: tuple, outputs: tuple, path: Path) -> None:
    _onnx_extra()
    axes = {name: {0: "batch"} for name in inputs}
    axes.update({name: {0: "batch"} for name in outputs if name not in ("A", "B")})

    def write(tmp: Path) -> None:
        # The TorchScript-based exporter. torch 2.13 deprecates it, but its torch.export-based
        # successor failed to decompose this graph ("Failed to decompose the FX graph"), took
        # 15 s where this takes 2 s, and needs onnxscript as well.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # its own, and its internals
            # The model's shape checks are Python bools on static shapes: right to trace.
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            # A prior's graph slices x[:, a:b] with the steps ONNX's constant folder skips.
            warnings.filterwarnings("ignore", "Constant folding - Only steps=1", UserWarning)
            torch.onnx.export(
                module,
                args,
                str(tmp),
                input_names=list(inputs),
                output_names=list(outputs),
                dynamic_axes=axes,
                opset_version=_OPSET,
                dynamo=False,
            )

    atomic_write(path, write)


def _write_torchscript(module: nn.Module, args: tuple, path: Path) -> None:
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # static shape checks
        # torch 2.13 deprecates TorchScript; the format is kept for C++ targets (libtorch).
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(module, args, check_trace=False)
    atomic_write(path, lambda tmp: traced.save(str(tmp)))


def numpy_payload(model: Any, controller: dict[str, Any] | None) -> dict[str, np.ndarray]:
    with torch.no_grad():
        a, b = (t.detach().double().cpu().numpy() for t in model.linear.matrices())
        weights = {k: v.detach().double().cpu().numpy() for k, v in model.state_dict().items()}
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "n": int(model.n),
        "dt": float(model.dt),
        "model_config": model.config.to_dict(),
        "A": a.tolist(),
        "B": b.tolist(),
        "controller": controller,
    }
    if int(model.m) > 1:
        # A new version, so that a version-1 reader refuses the file instead of misreading
        # it; a single-input file stays exactly as it was.
        perm = model.gain.permutation
        meta.update(
            version=VERSION_MULTI,
            m=int(model.m),
            indices=[int(k) for k in model.indices],
            gain_permutation=None if perm is None else [int(p) for p in perm],
        )
    return {**weights, "__meta__": np.array(json.dumps(meta))}


def write_numpy(payload: dict[str, np.ndarray], path: Path) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **payload)

    atomic_write(path, write)


def _write_c(ctrl: Any, path: Path) -> None:
    """The controller as C99 source, from the numbers of its numpy export."""
    payload = numpy_payload(ctrl.model, controller_constants(ctrl))
    meta = json.loads(str(payload.pop("__meta__")))
    real = "double" if ctrl.model.A.dtype == torch.float64 else "float"
    source = c_controller_source(NumpyModel(payload, meta), meta["controller"], real)
    atomic_write_text(path, source)


def refuse_prior(model: Any, what: str) -> None:
    """One line (ArgumentError) for a model with a prior where ``what`` (a format, or the
    model's parts) cannot carry it: the prior's ``phi``, ``alpha`` and ``beta`` are Lie
    derivatives of the user's Python ``f`` and ``g``, which the numpy file and the C source
    do not hold, and its ``phi^-1`` is a Newton iteration. Its controller exports as ONNX
    or TorchScript (:mod:`flinn.export.plain_graph`)."""
    spec = getattr(model.config, "prior", None)
    if spec is not None:
        raise ArgumentError(
            f"this model corrects the prior {spec.split(':sha256:')[0]!r}: {what} cannot "
            "carry a prior's maps; export its controller as onnx or torchscript, or use the "
            "model from Python (flinn.load)"
        )


def _check_format(fmt: str, path: str | Path) -> Path:
    if fmt not in FORMATS:
        raise ArgumentError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    return Path(path)


def export_controller(ctrl: Any, fmt: str, path: str | Path) -> Path:
    """Write a linearizing controller of a model with ``m`` inputs
    (:class:`~flinn.feedback.LinearizingController`, one class for every ``m``), regulating to its
    ``x_eq``, with the law of :class:`~flinn.export.graph.ControllerGraph`.

    ONNX and TorchScript: inputs ``x (B, n)`` and ``q (B, m)`` (one integrator per output)
    -> outputs ``u (B, m)``, ``q_next (B, m)``, ``x_outside (B, n)``, ``u_outside (B, m)``,
    ``saturated (B, m)``; for one input ``q``, ``u``, ``q_next``, ``u_outside`` and
    ``saturated`` are ``(B,)``. Flags as 0/1, all in the model's dtype. Feed ``q_next`` back
    as ``q`` at the next sample (start from zeros). numpy: weights plus constants, read by
    :class:`~flinn.export.numpy_runtime.NumpyController` (header version 1 for one input, 2
    for more). c: a self-contained C99 file (:mod:`flinn.export.c_source`). A model with a
    prior exports as ONNX or TorchScript only (:func:`refuse_prior`). Returns the path
    written.
    """
    path = _check_format(fmt, path)
    if fmt in ("c", "numpy"):
        refuse_prior(ctrl.model, f"the {fmt} format")
    if fmt == "c":
        _write_c(ctrl, path)
        return path
    if fmt == "numpy":
        write_numpy(numpy_payload(ctrl.model, controller_constants(ctrl)), path)
        return path
    graph: nn.Module = ControllerGraph(ctrl).eval()
    example = _example(ctrl.n, ctrl.model.A.dtype, int(ctrl.model.m))
    prior = getattr(ctrl.model, "has_prior", False)
    if prior:
        graph = plain_module(graph, example)  # the prior's Lie derivatives as plain operations
    try:
        if fmt == "onnx":
            _write_onnx(graph, example, INPUTS, OUTPUTS, path)
        else:
            _write_torchscript(graph, example, path)
    except RuntimeError as err:
        if not prior:
            raise
        raise ArgumentError(
            f"the {fmt} exporter cannot write this prior's graph ({first_line(err)}); use the "
            "model from Python (flinn.load)"
        ) from None
    return path


def export_model_parts(model: Any, fmt: str, path: str | Path) -> Path:
    """Write a model's ``phi``, ``phi_inverse``, ``alpha``, ``beta`` and ``(A, B)``.

    ONNX and TorchScript: one graph ``(x (B, n), z (B, n)) -> (phi(x), phi_inverse(z),
    alpha(x), beta(x), A (n, n), B (n, 1))``, with ``alpha (B,)`` and ``beta (B,)`` for one
    input; for ``m >= 2`` inputs ``alpha (B, m)``, ``beta (B, m, m)`` and ``B (n, m)``.
    numpy: the same file as a controller export, without the controller
    (:class:`~flinn.export.numpy_runtime.NumpyModel`).
    """
    path = _check_format(fmt, path)
    refuse_prior(model, "the model's parts (phi^-1 is the prior's Newton iteration)")
    if fmt == "c":
        raise ArgumentError("the C format writes controllers only (--what controller)")
    if fmt == "numpy":
        write_numpy(numpy_payload(model, None), path)
        return path
    parts = _ModelParts(model).eval()
    x = _example(model.n, model.A.dtype)[0]
    if fmt == "onnx":
        _write_onnx(parts, (x, x.clone()), ("x", "z"), PART_OUTPUTS, path)
    else:
        _write_torchscript(parts, (x, x.clone()), path)
    return path


class OnnxController:
    """Run an exported ONNX controller with onnxruntime: ``u, q_next, *flags = step(x, q)``.

    ``x`` float ``(B, n)`` and ``q`` ``(B,)`` (``(B, m)`` for ``m >= 2`` inputs) numpy
    arrays, cast to the graph's float type.
    """

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise FlinnError(
                "running ONNX needs onnxruntime: pip install 'flinn[export]'"
            ) from None
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        kind = self.session.get_inputs()[0].type
        self.dtype = np.float64 if "double" in kind else np.float32

    def step(self, x: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
        """``[u, q_next, x_outside, u_outside, saturated]``."""
        with np.errstate(over="ignore"):  # beyond float32's range: infinity, a faulty sample
            feed = {"x": np.asarray(x, self.dtype), "q": np.asarray(q, self.dtype)}
        return self.session.run(None, feed)
