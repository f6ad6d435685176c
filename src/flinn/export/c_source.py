"""The exported controller as one self-contained C99 source file (no libraries beyond libm).

For a target where no Python, torch or onnxruntime runs (a real-time loop on an embedded CPU),
:func:`c_controller_source` writes the law of :class:`~flinn.export.graph.ControllerGraph`
(one input) as C: every weight a ``static const`` array, every network an unrolled sequence
of dense layers, no allocation, no global state. The file defines::

    void flinn_controller(const flinn_real x[FLINN_N], flinn_real q,
                          flinn_real *u, flinn_real *q_next,
                          int x_outside[FLINN_N], int *u_outside, int *saturated);

    void flinn_controller_batch(int batch, const flinn_real *x, const flinn_real *q,
                                flinn_real *u, flinn_real *q_next,
                                int *x_outside, int *u_outside, int *saturated);

``flinn_real`` is ``float`` for a float32 model (``expf``, ``tanhf``) and ``double`` for a
float64 one. ``x`` is sampled every ``FLINN_DT`` seconds; feed ``q_next`` back as ``q`` at the
next sample, starting from 0. The batch form takes row-major ``x (batch, n)``.

The numbers are those of the numpy export (:class:`~flinn.export.numpy_runtime.NumpyModel`),
folded in float64 where that saves work on the target: ``K`` through phi's final linear layer
(``v = c . (W^T K) + const + k_i q``) and the bounded scale ``s_bound tanh(raw / s_bound)``'s
inner division into the last layer of each coupling network. The same law to float rounding.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import ArgumentError
from .numpy_runtime import NumpyModel, safe_input

__all__ = ["Writer", "assemble", "c_controller_source", "coupling_lines", "header"]


def c_controller_source(model: NumpyModel, constants: dict[str, Any], real: str = "float") -> str:
    """C99 source of the single-input controller with these constants (see the module doc).

    Args:
        model: the exported model's numbers.
        constants: the controller's constants (:func:`~flinn.export.graph.controller_constants`).
        real: the C floating type, "float" or "double".

    Raises:
        ArgumentError: ``m >= 2`` inputs (see :mod:`~flinn.export.c_source_multi`), or an
            unknown type.
    """
    if model.m != 1:
        raise ArgumentError(
            f"this model has {model.m} inputs: c_source_multi.multi_c_controller_source "
            "writes its controller"
        )
    writer = Writer(real)
    body = _controller_body(model, constants, writer)
    return assemble(writer, header(model, constants, real), body)


def assemble(writer: Writer, head: str, body: str) -> str:
    """The whole file: header, weight arrays, network functions, the controller."""
    return "\n".join([head, *writer.arrays, "", *writer.functions, body])


class Writer:
    """Collects the weight arrays and the network functions of one source file."""

    def __init__(self, real: str) -> None:
        if real not in ("float", "double"):
            raise ArgumentError(f"real must be 'float' or 'double', got {real!r}")
        self.real = real
        self.arrays: list[str] = []
        self.functions: list[str] = []

    def number(self, value: float) -> str:
        text = repr(float(value))
        if "inf" in text or "nan" in text:
            raise ArgumentError(f"a controller constant is not finite: {value}")
        if "e" not in text and "." not in text:
            text += ".0"
        return text + ("f" if self.real == "float" else "")

    def array(self, name: str, values: Iterable[float]) -> str:
        items = [self.number(v) for v in values]
        lines = [", ".join(items[k : k + 6]) for k in range(0, len(items), 6)]
        body = ",\n    ".join(lines)
        self.arrays.append(f"static const flinn_real {name}[{len(items)}] = {{\n    {body}\n}};")
        return name

    def network(self, name: str, layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> str:
        """``static void name(const flinn_real *in, flinn_real *out)``: dense layers with
        SiLU between them; ``layers`` as :class:`~flinn.export.numpy_runtime._MLP` holds them
        (``w`` of shape ``(in, out)``)."""
        widest = max(w.shape[1] for w, _ in layers)
        lines = [
            f"static void {name}(const flinn_real *in, flinn_real *out) {{",
            f"    flinn_real a[{widest}], b[{widest}];",
        ]
        source = "in"
        for k, (w, bias) in enumerate(layers):
            last = k == len(layers) - 1
            target = "out" if last else ("a" if k % 2 == 0 else "b")
            wname = self.array(f"{name}_w{k}", np.ascontiguousarray(w).ravel())  # (in, out)
            bname = self.array(f"{name}_b{k}", bias)
            lines.append(
                f"    flinn_dense({wname}, {bname}, {source}, {target}, {w.shape[1]}, "
                f"{w.shape[0]}, {0 if last else 1});"
            )
            source = target
        lines.append("}")
        self.functions.append("\n".join(lines) + "\n")
        return name


_LAW = """ *   z      = phi(x)
 *   v      = v_eq + K (z - z_eq) + k_i q
 *   u_raw  = alpha(x) + beta(x) v,   u = clip(u_raw)
 *   q_next = q + dt (x[output] - x_eq[output])   unless the clip would wind it up"""


def header(model: NumpyModel, c: dict[str, Any], real: str, law: str | None = None) -> str:
    """The file's comment, includes, sizes, types and the dense layer."""
    suffix = "f" if real == "float" else ""
    if model.m == 1:
        setting = (
            f"One input, n = {model.n} states, sampled every {c['dt']!r} s. Regulation to\n"
            f" * x_eq = {list(c['x_eq'])}, u clipped to [{c['u_bounds'][0]!r}, "
            f"{c['u_bounds'][1]!r}],\n * integrator {'on' if c['integral'] else 'off'} "
            f"(output state {c['output']})."
        )
    else:
        setting = (
            f"{model.m} inputs, n = {model.n} states, sampled every {c['dt']!r} s. Regulation "
            f"to\n * x_eq = {list(c['x_eq'])}, integrators {'on' if c['integral'] else 'off'} "
            f"(output states {c['outputs']})."
        )
    return f"""/* flinn {__version__}: an exported feedback-linearizing controller (generated).
 *
 * {setting}
 *
{law or _LAW}
 *
 * Flags: x_outside[i] (x left the training box), u_outside (u_raw left the training input
 * range), saturated (u was clipped). A sample with a NaN or infinite x or q (or a NaN u_raw)
 * gets u = clip(0), keeps q (0 if q is not finite) and raises every flag but the finite,
 * in-box states' x_outside. Compile with any C99 compiler and libm (-lm); at -O3 (without
 * -ffast-math, which would reorder the sums and drop the NaN checks) gcc vectorises the
 * dense layers.
 */
#include <math.h>

#define FLINN_N {model.n}
#define FLINN_M {model.m}
#define FLINN_DT {c["dt"]!r}

typedef {real} flinn_real;

#define FLINN_EXP exp{suffix}
#define FLINN_TANH tanh{suffix}

/* out[r] = b[r] + sum_c w[c * rows + r] in[c] (c in order), then SiLU a / (1 + exp(-a)) if
 * silu. The weights are stored column by column, so the inner loop runs over independent
 * outputs and vectorises without reordering any sum. */
static void flinn_dense(const flinn_real *w, const flinn_real *b, const flinn_real *in,
                        flinn_real *out, int rows, int cols, int silu) {{
    for (int r = 0; r < rows; ++r) out[r] = b[r];
    for (int c = 0; c < cols; ++c) {{
        const flinn_real *column = w + c * rows;
        const flinn_real scale = in[c];
        for (int r = 0; r < rows; ++r) out[r] += column[r] * scale;
    }}
    if (silu)
        for (int r = 0; r < rows; ++r) out[r] = out[r] / ((flinn_real)1 + FLINN_EXP(-out[r]));
}}
"""


def coupling_lines(model: NumpyModel, w: Writer) -> list[str]:
    """Statements updating ``cols`` (the normalised state) through phi's coupling blocks."""
    n, bound = model.n, model.s_bound
    lines: list[str] = []
    for j, (kind, params) in enumerate(model.blocks):
        for i in range(n):
            if kind == "constants":  # n = 1: (s, t) are learned constants
                s = bound * np.tanh(float(params[0]) / bound)
                lines.append(
                    f"    cols[0] = cols[0] * {w.number(np.exp(s))} + {w.number(params[1])};"
                )
                continue
            layers = list(params[i].layers)
            last_w, last_b = layers[-1]
            scale = np.array([1.0 / bound, 1.0])  # raw_s / s_bound folded into the weights
            layers[-1] = (last_w * scale, last_b * scale)
            net = w.network(f"flinn_coupling_{j}_{i}", layers)
            others = ", ".join(f"cols[{k}]" for k in range(n) if k != i)
            lines += [
                "    {",
                f"        const flinn_real others[{n - 1}] = {{{others}}};",
                "        flinn_real st[2];",
                f"        {net}(others, st);",
                f"        cols[{i}] = cols[{i}] * FLINN_EXP({w.number(bound)} * "
                f"FLINN_TANH(st[0])) + st[1];",
                "    }",
            ]
    return lines


def _controller_body(model: NumpyModel, c: dict[str, Any], w: Writer) -> str:
    gain = model.W.T @ np.asarray(c["K"], dtype=np.float64)  # v = cols . (W^T K) + offset
    offset = float(c["v_eq"]) + float((model.bias - np.asarray(c["z_eq"])) @ np.asarray(c["K"]))
    w.array("flinn_x_mean", model.x_mean)
    w.array("flinn_x_inv_std", 1.0 / model.x_std)
    w.array("flinn_gain", gain)
    w.array("flinn_x_min", c["x_min"])
    w.array("flinn_x_max", c["x_max"])
    w.network("flinn_alpha_net", model.alpha_net.layers)
    w.network("flinn_beta_net", model.beta_net.layers)
    eps, num = model.eps1, w.number
    lo, hi = (num(b) for b in c["u_bounds"])
    gamma = f"    a = {num(-model.u_mean / model.u_std)} - a * b;\n" if model.gamma_form else ""
    integrate = (
        f"""    {{
        const flinn_real err = x[{c["output"]}] - {num(c["x_eq"][c["output"]])};
        const flinn_real push = beta * {num(c["k_i"])} * err;
        const int wind = (u_raw > {hi} && push > 0) || (u_raw < {lo} && push < 0);
        *q_next = wind ? q : q + {num(c["dt"])} * err;
    }}
"""
        if c["integral"]
        else "    *q_next = 0;\n"
    )
    coupling = "\n".join(coupling_lines(model, w))
    return f"""void flinn_controller(const flinn_real x[FLINN_N], flinn_real q, flinn_real *u,
                      flinn_real *q_next, int x_outside[FLINN_N], int *u_outside,
                      int *saturated) {{
    flinn_real cols[FLINN_N], a, b, beta, v, u_raw;
    for (int i = 0; i < FLINN_N; ++i) cols[i] = (x[i] - flinn_x_mean[i]) * flinn_x_inv_std[i];
    flinn_alpha_net(cols, &a);
    flinn_beta_net(cols, &b);
    if (!(b >= {num(eps)} || b <= -{num(eps)})) b = b >= 0 ? {num(eps)} : -{num(eps)};
{gamma}{coupling}
    v = {num(offset)} + {num(c["k_i"])} * q;
    for (int i = 0; i < FLINN_N; ++i) v += cols[i] * flinn_gain[i];
    beta = b * {num(model.u_std)};
    u_raw = a * {num(model.u_std)} + {num(model.u_mean)} + beta * v;
    *u = u_raw < {lo} ? {lo} : (u_raw > {hi} ? {hi} : u_raw);
{integrate}    int faulty = isnan(u_raw) || !isfinite(q);
    for (int i = 0; i < FLINN_N; ++i) {{
        x_outside[i] = !(x[i] >= flinn_x_min[i] && x[i] <= flinn_x_max[i]);
        faulty |= !isfinite(x[i]);
    }}
    *u_outside = faulty || u_raw < {num(c["u_min"])} || u_raw > {num(c["u_max"])};
    *saturated = faulty || *u != u_raw;
    if (faulty) {{ /* a dropped sensor: the safe input, the integrator kept */
        *u = {num(float(safe_input(*c["u_bounds"])))};
        *q_next = isfinite(q) ? q : 0;
    }}
}}

void flinn_controller_batch(int batch, const flinn_real *x, const flinn_real *q,
                            flinn_real *u, flinn_real *q_next, int *x_outside,
                            int *u_outside, int *saturated) {{
    for (int k = 0; k < batch; ++k)
        flinn_controller(x + k * FLINN_N, q[k], u + k, q_next + k, x_outside + k * FLINN_N,
                         u_outside + k, saturated + k);
}}
"""
