"""A module whose forward runs nested autograd, as a graph of plain operations.

A model with a prior computes ``phi``, ``alpha`` and ``beta`` from the prior's Lie
derivatives, by ``torch.autograd.grad`` on the user's ``f`` and ``g``
(:mod:`flinn.analytic`). Neither TorchScript tracing nor the ONNX exporter records a
backward pass reliably, so :func:`plain_module` first writes the forward out as ATen
operations with ``make_fx`` (which runs the backward and records what it computes, with a
symbolic batch size), then removes in-place writes (``functionalize``; the user's ``g`` may
fill a zero tensor by index), and last rewrites the few operations that tracing would freeze
to the example's batch or that the ONNX exporter has no rule for:

* sizes read from the batch (``sym_size``) and the ops that take them (``view``, ``expand``)
  become tensor methods, which tracing records as shapes;
* ``select_backward``/``slice_backward`` (the gradient of ``x[:, i]``, ``x[:, a:b]``) become a
  zero pad of the gradient, ``select_scatter``/``slice_scatter`` a concatenation, both along
  a state dimension of fixed size;
* ``fill``/``full_like`` (what ``functionalize`` makes of ``g[:, i] = value``) become
  ``zeros_like(x) + value``, whose traced value tracing keeps;
* copies and aliases (``_to_copy``, ``lift_fresh_copy``, ``alias``) become ``to``, ``clone``
  and nothing.

The result is checked against the module on a second batch size before it is returned.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, fx, nn

from ..errors import ArgumentError

__all__ = ["first_line", "plain_module"]

_ATEN = torch.ops.aten


def _select_backward(grad: Tensor, size: int, dim: int, index: int) -> Tensor:
    """The gradient of ``x.select(dim, index)`` for ``x.shape[dim] == size``."""
    pad = [0, 0] * (grad.dim() - dim) + [index, size - index - 1]
    return F.pad(grad.unsqueeze(dim), pad)


def _slice_backward(grad: Tensor, size: int, dim: int, start: int, end: int) -> Tensor:
    """The gradient of ``x.narrow(dim, start, end - start)`` for ``x.shape[dim] == size``."""
    pad = [0, 0] * (grad.dim() - 1 - dim) + [start, size - end]
    return F.pad(grad, pad)


def _select_scatter(base: Tensor, src: Tensor, dim: int, index: int) -> Tensor:
    size = base.shape[dim]
    parts = [base.narrow(dim, 0, index), src.unsqueeze(dim)]
    return torch.cat([*parts, base.narrow(dim, index + 1, size - index - 1)], dim)


def _slice_scatter(base: Tensor, src: Tensor, dim: int, start: int, end: int) -> Tensor:
    size = base.shape[dim]
    parts = [base.narrow(dim, 0, start), src, base.narrow(dim, end, size - end)]
    return torch.cat(parts, dim)


def _full_like(x: Tensor, value: Tensor) -> Tensor:
    return torch.zeros_like(x) + value


def _fixed(sizes: list, dim: int, what: str) -> tuple[int, int]:
    """``(dim, sizes[dim])`` with ``dim`` made non-negative; the size must not be the batch."""
    dim = dim % len(sizes)
    size = sizes[dim]
    if not isinstance(size, int):
        raise ArgumentError(f"the prior's {what} runs along the batch; it cannot be exported")
    return dim, size


def _clip(value: int | None, size: int, default: int) -> int:
    if value is None:
        return default
    return min(max(value + size if value < 0 else value, 0), size)


_WHOLE = 2**62  # an end at or past this is "to the end" (``x[:, a:]`` ends at 2^63 - 1)


def _whole(start: int | None, end: int | None, step: int | None) -> bool:
    """Whether a slice ``start:end:step`` keeps the whole dimension, whatever its size."""
    return start in (None, 0) and (end is None or end >= _WHOLE) and step in (None, 1)


def _drop(node: fx.Node, keep: fx.Node) -> None:
    node.replace_all_uses_with(keep)
    node.graph.erase_node(node)


def _rewrite_backward(node: fx.Node) -> None:
    if node.target is _ATEN.select_backward.default:
        grad, sizes, dim, index = node.args
        dim, size = _fixed(sizes, dim, "indexing")
        node.target, node.args = _select_backward, (grad, size, dim, index % size)
        return
    grad, sizes, dim, start, end, step = node.args
    if _whole(start, end, step):  # x[:, ...]'s ":" on the batch: the identity
        _drop(node, grad)
        return
    dim, size = _fixed(sizes, dim, "slicing")
    if step != 1:
        raise ArgumentError("the prior's f or g slices with a step; it cannot be exported")
    bounds = (_clip(start, size, 0), _clip(end, size, size))
    node.target, node.args = _slice_backward, (grad, size, dim, *bounds)


def _rewrite_scatter(node: fx.Node) -> None:
    if node.target is _ATEN.select_scatter.default:
        base, src, dim, index = node.args
        dim, size = _fixed(list(base.meta["val"].shape), dim, "indexing")
        node.target, node.args = _select_scatter, (base, src, dim, index % size)
        return
    defaults = (None, None, 0, None, None, 1)  # slice_scatter(base, src, dim, start, end, step)
    base, src, dim, start, end, step = (*node.args, *defaults[len(node.args) :])
    if _whole(start, end, step):
        _drop(node, src)
        return
    if step not in (None, 1):
        raise ArgumentError("the prior's f or g writes a strided slice; it cannot be exported")
    size = _fixed(list(base.meta["val"].shape), dim, "slicing")[1]
    bounds = (_clip(start, size, 0), _clip(end, size, size))
    node.target, node.args, node.kwargs = _slice_scatter, (base, src, dim, *bounds), {}


def _to_method(name: str) -> Callable[[fx.Node], None]:
    def rewrite(node: fx.Node) -> None:
        node.op, node.target = "call_method", name

    return rewrite


def _to_dtype(node: fx.Node) -> None:
    dtype = node.kwargs.get("dtype")
    if dtype is None:  # a copy to the same device (the export runs on the CPU)
        node.target, node.kwargs = _ATEN.clone.default, {}
        return
    node.op, node.target, node.kwargs = "call_method", "to", {"dtype": dtype}


def _full_like_value(node: fx.Node) -> None:
    # Tracing records the fill value as a tensor, which aten::full_like does not take.
    if node.kwargs.get("dtype") is None and node.kwargs.get("memory_format") is None:
        node.target, node.args, node.kwargs = _full_like, node.args[:2], {}


def _fill(node: fx.Node) -> None:  # what functionalize makes of g[:, i] = value
    node.target = _full_like


def _clone(node: fx.Node) -> None:
    node.target = _ATEN.clone.default


_REWRITES: dict[object, Callable[[fx.Node], None]] = {
    _ATEN.sym_size.int: _to_method("size"),
    _ATEN.view.default: _to_method("reshape"),
    _ATEN._unsafe_view.default: _to_method("reshape"),
    _ATEN.expand.default: _to_method("expand"),
    _ATEN._to_copy.default: _to_dtype,
    _ATEN.lift_fresh_copy.default: _clone,
    _ATEN.full_like.default: _full_like_value,
    _ATEN.fill.Tensor: _fill,
    _ATEN.fill.Scalar: _fill,
    _ATEN.select_backward.default: _rewrite_backward,
    _ATEN.slice_backward.default: _rewrite_backward,
    _ATEN.select_scatter.default: _rewrite_scatter,
    _ATEN.slice_scatter.default: _rewrite_scatter,
}


def _rewrite(graph_module: fx.GraphModule) -> fx.GraphModule:
    graph = graph_module.graph
    for node in list(graph.nodes):
        if node.op != "call_function":
            continue
        if node.target is _ATEN.alias.default:
            node.replace_all_uses_with(node.args[0])
            graph.erase_node(node)
        elif node.target in _REWRITES:
            _REWRITES[node.target](node)
    graph.lint()
    graph_module.recompile()
    return graph_module


def _example(args: tuple[Tensor, ...], batch: int) -> tuple[Tensor, ...]:
    return tuple(torch.zeros(batch, *a.shape[1:], dtype=a.dtype) for a in args)


def plain_module(module: nn.Module, args: tuple[Tensor, ...]) -> fx.GraphModule:
    """``module`` (batch-first inputs shaped like ``args``) as a graph of plain operations,
    for any batch size. Raises :class:`ArgumentError` (one line) where the result differs
    from ``module`` on a second batch."""
    from torch.fx.experimental.proxy_tensor import make_fx

    # A batch unlike every other input dimension: make_fx gives equal sizes one symbol.
    others = {d for a in args for d in a.shape[1:]}
    batch = next(b for b in range(3, 64) if b not in others)
    example = _example(args, batch)

    def batch_free(*inputs: Tensor) -> object:
        # Comparing the other sizes fixes them in the trace: only the batch stays a symbol.
        if any(t.shape[1:] != a.shape[1:] for t, a in zip(inputs, args, strict=True)):
            raise ArgumentError("plain_module: an input's shape differs from the example's")
        return module(*inputs)

    try:
        with torch.no_grad():
            traced = make_fx(batch_free, tracing_mode="symbolic", _allow_non_fake_inputs=True)
            functional = torch.func.functionalize(traced(*example), remove="mutations")
            flat = make_fx(functional, tracing_mode="symbolic", _allow_non_fake_inputs=True)
            plain = _rewrite(flat(*example))
    except ArgumentError:
        raise
    except (RuntimeError, TypeError, ValueError, NotImplementedError) as err:
        # e.g. Python control flow on the state's values in the prior's f or g
        raise ArgumentError(f"{_UNWRITTEN} ({first_line(err)}); use it from Python") from None
    _check(module, plain, args, batch)
    return plain


_UNWRITTEN = "the model's prior could not be written out as plain operations"


def first_line(err: BaseException) -> str:
    """``"Type: first line of the message"``, at most 200 characters (for one-line errors)."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}"[:200]


def _check(module: nn.Module, plain: fx.GraphModule, args: tuple[Tensor, ...], batch: int) -> None:
    gen = torch.Generator().manual_seed(0)
    probe = tuple(torch.randn(batch + 2, *a.shape[1:], generator=gen, dtype=a.dtype) for a in args)
    with torch.no_grad():
        want, got = module(*probe), plain(*probe)
    for w, g in zip(want, got, strict=True):
        if not torch.allclose(w, g, rtol=1e-5, atol=1e-6, equal_nan=True):
            gap = float((w - g).abs().max())
            raise ArgumentError(f"{_UNWRITTEN} (the traced graph differs by {gap:.3g})")
