"""The exported controller as one self-contained C99 source file (no libraries beyond libm).

For a target where no Python, torch or onnxruntime runs (a real-time loop on an embedded CPU),
:func:`c_controller_source` writes the law of :class:`~flinn.export.graph.ControllerGraph`
for ``m`` inputs as C: every weight a ``static const`` array, every network an unrolled
sequence of dense layers, no allocation, no global state. The file defines::

    void flinn_controller(const flinn_real x[FLINN_N], const flinn_real q[FLINN_M],
                          flinn_real u[FLINN_M], flinn_real q_next[FLINN_M],
                          int x_outside[FLINN_N], int u_outside[FLINN_M],
                          int saturated[FLINN_M]);

    void flinn_controller_batch(int batch, const flinn_real *x, const flinn_real *q,
                                flinn_real *u, flinn_real *q_next,
                                int *x_outside, int *u_outside, int *saturated);

For one input (``FLINN_M`` 1) ``flinn_controller`` takes the integrator as a number, as it
always has: ``(x, flinn_real q, flinn_real *u, flinn_real *q_next, int x_outside[FLINN_N],
int *u_outside, int *saturated)``.

``flinn_real`` is ``float`` for a float32 model (``expf``, ``tanhf``) and ``double`` for a
float64 one. ``x`` is sampled every ``FLINN_DT`` seconds; feed ``q_next`` back as ``q`` at the
next sample, starting from 0. The batch form takes row-major ``x (batch, n)`` and
``q (batch, m)``.

The numbers are those of the numpy export (:class:`~flinn.export.numpy_runtime.NumpyModel`),
folded in float64 where that saves work on the target: ``K`` through phi's final linear layer
(``v = off + G c + K_i q`` with ``G = K W``) and the bounded scale ``s_bound tanh(raw /
s_bound)``'s inner division into the last layer of each coupling network. ``beta = diag(std_u)
P L D U`` is built from the gain network's ``m^2`` outputs as
:class:`~flinn.models.input_gain.InvertibleGain` lays them out. The same law to float rounding.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import ArgumentError
from .numpy_runtime import FLOAT32_OVERFLOW, NumpyModel, chain_constants, safe_input

__all__ = ["Writer", "c_controller_source", "coupling_lines", "header"]


def c_controller_source(model: NumpyModel, constants: dict[str, Any], real: str = "float") -> str:
    """C99 source of the controller with these constants (see the module doc).

    Args:
        model: the exported model's numbers.
        constants: the controller's constants as the numpy export stores them
            (:func:`~flinn.export.graph.controller_constants`, version 1 or 2).
        real: the C floating type, "float" or "double".

    Raises:
        ArgumentError: an unknown type, or constants of another number of inputs.
    """
    c = chain_constants(constants)
    if c["m"] != model.m:
        raise ArgumentError(f"the constants are of {c['m']} inputs, the model has {model.m}")
    writer = Writer(real)
    body = _controller_body(model, c, writer)
    head = header(model, c, real)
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


_LAW = """ *   z      = phi(x)                                        (n)
 *   v      = v_eq + K (z - z_eq) + K_i q                   (m), K (m, n), K_i (m, m)
 *   u_raw  = alpha(x) + beta(x) v,  u = clip(u_raw)        (m), beta (m, m)
 *   q_next = q + dt (x[outputs] - x_eq[outputs])           one integrator per output,
 *            except that integrator i holds where its increment would push a clipped
 *            input further out"""


def header(model: NumpyModel, c: dict[str, Any], real: str) -> str:
    """The file's comment, includes, sizes, types and the dense layer (``c`` as
    :func:`~flinn.export.numpy_runtime.chain_constants` gives it)."""
    suffix = "f" if real == "float" else ""
    pairs = zip(c["lo"].tolist(), c["hi"].tolist(), strict=True)
    bounds = ", ".join(f"[{lo!r}, {hi!r}]" for lo, hi in pairs)
    inputs = "One input" if model.m == 1 else f"{model.m} inputs"
    setting = (
        f"{inputs}, n = {model.n} states, sampled every {c['dt']!r} s. Regulation "
        f"to\n * x_eq = {c['x_eq'].tolist()}, u clipped to {bounds},\n * integrators "
        f"{'on' if c['integral'] else 'off'} (output states {c['outputs']})."
    )
    return f"""/* flinn {__version__}: an exported feedback-linearizing controller (generated).
 *
 * {setting}
 *
{_LAW}
 *
 * Flags: x_outside[i] (x left the training box), u_outside (u_raw left the training input
 * range), saturated (u was clipped). A faulty sample, with an x, q or u_raw component that
 * float32 cannot hold (NaN, infinite, or |.| >= FLINN_FLOAT32_OVERFLOW: the rule of every
 * export format), gets u = clip(0), keeps q (0 where q is such a value) and raises every
 * flag but the in-range, in-box states' x_outside. Compile with any C99 compiler and libm
 * (-lm); at -O3 (without -ffast-math, which would reorder the sums and drop the NaN checks)
 * gcc vectorises the dense layers.
 */
#include <math.h>

#define FLINN_N {model.n}
#define FLINN_M {model.m}
#define FLINN_DT {c["dt"]!r}
/* 2^128 - 2^103: the smallest magnitude float32 rounds to infinity. */
#define FLINN_FLOAT32_OVERFLOW {FLOAT32_OVERFLOW!r}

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


def _gain_lines(model: NumpyModel, num: Any) -> list[str]:
    """Statements giving ``g`` = P L D U (m x m, row-major) from the raw outputs ``raw``."""
    m, k = model.m, model.m * (model.m - 1) // 2
    eps = num(model.eps1)
    floor = f"if (!(d[i] >= {eps} || d[i] <= -{eps})) d[i] = d[i] >= 0 ? {eps} : -{eps};"
    lines = [
        f"    flinn_real d[{m}], lower[{m * m}] = {{0}}, upper[{m * m}] = {{0}}, ldu[{m * m}];",
        f"    for (int i = 0; i < {m}; ++i) {{",
        "        d[i] = raw[i];",
        f"        {floor}",
        f"        lower[i * {m} + i] = 1;",
        f"        upper[i * {m} + i] = 1;",
        "    }",
    ]
    for j, (r, c) in enumerate(zip(*np.tril_indices(m, -1), strict=True)):
        lines.append(f"    lower[{r * m + c}] = raw[{m + j}];")
    for j, (r, c) in enumerate(zip(*np.triu_indices(m, 1), strict=True)):
        lines.append(f"    upper[{r * m + c}] = raw[{m + k + j}];")
    order = model.permutation or list(range(m))
    lines += [
        f"    for (int r = 0; r < {m}; ++r)",
        f"        for (int c = 0; c < {m}; ++c) {{",
        "            flinn_real acc = 0;",
        f"            for (int j = 0; j < {m}; ++j) acc += lower[r * {m} + j] * d[j] * "
        f"upper[j * {m} + c];",
        f"            ldu[r * {m} + c] = acc;",
        "        }",
        f"    static const int flinn_perm[{m}] = {{{', '.join(str(p) for p in order)}}};",
        f"    for (int r = 0; r < {m}; ++r)",
        f"        for (int c = 0; c < {m}; ++c) g[r * {m} + c] = ldu[flinn_perm[r] * {m} + c];",
    ]
    return lines


def _arrays(model: NumpyModel, c: dict[str, Any], w: Writer) -> None:
    """The law's constant arrays and its two networks."""
    w.array("flinn_gain", (c["K"] @ model.W).ravel())  # (m, n): v = off + G cols + K_i q
    w.array("flinn_v_off", c["v_eq"] + c["K"] @ (model.bias - c["z_eq"]))
    w.array("flinn_k_i", c["K_i"].ravel())
    w.array("flinn_x_mean", model.x_mean)
    w.array("flinn_x_inv_std", 1.0 / model.x_std)
    w.array("flinn_u_mean", model.u_mean)
    w.array("flinn_u_std", model.u_std)
    w.array("flinn_lo", c["lo"])
    w.array("flinn_hi", c["hi"])
    w.array("flinn_u_safe", safe_input(c["lo"], c["hi"]))
    w.array("flinn_u_min", c["u_min"])
    w.array("flinn_u_max", c["u_max"])
    w.array("flinn_x_min", c["x_min"])
    w.array("flinn_x_max", c["x_max"])
    w.array("flinn_y_eq", c["y_eq"])
    w.network("flinn_alpha_net", model.alpha_net.layers)
    w.network("flinn_beta_net", model.beta_net.layers)


def _gamma_lines(m: int) -> list[str]:
    """``a = -mean_u / std_u - g a``: the gamma-beta form's alpha."""
    return [
        f"    for (int r = 0; r < {m}; ++r) {{",
        "        flinn_real acc = 0;",
        f"        for (int j = 0; j < {m}; ++j) acc += g[r * {m} + j] * a[j];",
        "        a_gamma[r] = -flinn_u_mean[r] / flinn_u_std[r] - acc;",
        "    }",
        f"    for (int r = 0; r < {m}; ++r) a[r] = a_gamma[r];",
    ]


def _integrator_lines(m: int, c: dict[str, Any], num: Any) -> list[str]:
    """``q_next``, each integrator frozen where it would wind a clipped input up."""
    if not c["integral"]:
        return [f"    for (int i = 0; i < {m}; ++i) q_next[i] = 0;"]
    return f"""    for (int i = 0; i < {m}; ++i) {{
        const flinn_real err = x[flinn_outputs[i]] - flinn_y_eq[i];
        int wind = 0;
        for (int j = 0; j < {m}; ++j) {{
            flinn_real bk = 0; /* (beta K_i)[j][i] */
            for (int l = 0; l < {m}; ++l) bk += beta[j * {m} + l] * flinn_k_i[l * {m} + i];
            const flinn_real push = bk * err;
            wind |= (u_raw[j] > flinn_hi[j] && push > 0) || (u_raw[j] < flinn_lo[j] && push < 0);
        }}
        q_next[i] = wind ? q[i] : q[i] + {num(c["dt"])} * err;
    }}""".split("\n")


def _fault_lines(n: int, m: int) -> list[str]:
    """The fault rule and the flags (the module doc of :mod:`~flinn.export.graph`)."""
    return [
        "    int faulty = 0;",
        f"    for (int i = 0; i < {n}; ++i) {{",
        "        x_outside[i] = !(x[i] >= flinn_x_min[i] && x[i] <= flinn_x_max[i]);",
        "        faulty |= !(fabs(x[i]) < FLINN_FLOAT32_OVERFLOW);",
        "    }",
        f"    for (int r = 0; r < {m}; ++r)",
        "        faulty |= !(fabs(u_raw[r]) < FLINN_FLOAT32_OVERFLOW && "
        "fabs(q[r]) < FLINN_FLOAT32_OVERFLOW);",
        f"    for (int r = 0; r < {m}; ++r) {{",
        "        u_outside[r] = faulty || u_raw[r] < flinn_u_min[r] || u_raw[r] > flinn_u_max[r];",
        "        saturated[r] = faulty || u[r] != u_raw[r];",
        "        if (faulty) { /* a dropped sensor: the safe input, the integrators kept */",
        "            u[r] = flinn_u_safe[r];",
        "            q_next[r] = fabs(q[r]) < FLINN_FLOAT32_OVERFLOW ? q[r] : 0;",
        "        }",
        "    }",
    ]


_ONE_INPUT = """
void flinn_controller(const flinn_real x[FLINN_N], flinn_real q, flinn_real *u,
                      flinn_real *q_next, int x_outside[FLINN_N], int *u_outside,
                      int *saturated) {
    flinn_law(x, &q, u, q_next, x_outside, u_outside, saturated);
}
"""


def _controller_body(model: NumpyModel, c: dict[str, Any], w: Writer) -> str:
    """The law as C: ``flinn_controller`` (arrays; one input: ``flinn_law`` and the scalar
    wrapper) and ``flinn_controller_batch``."""
    n, m, num = model.n, model.m, w.number
    _arrays(model, c, w)
    outputs = ", ".join(str(int(i)) for i in c["outputs"])
    name = "flinn_controller" if m > 1 else "static void flinn_law"
    lines = [
        f"{'void ' if m > 1 else ''}{name}(const flinn_real x[FLINN_N], const flinn_real "
        "q[FLINN_M],",
        "    flinn_real u[FLINN_M], flinn_real q_next[FLINN_M], int x_outside[FLINN_N],",
        "    int u_outside[FLINN_M], int saturated[FLINN_M]) {",
        f"    static const int flinn_outputs[{m}] = {{{outputs}}};",
        f"    flinn_real cols[{n}], a[{m}], a_gamma[{m}], raw[{m * m}], g[{m * m}], "
        f"beta[{m * m}], v[{m}], u_raw[{m}];",
        "    (void)a_gamma;",
        f"    for (int i = 0; i < {n}; ++i) cols[i] = (x[i] - flinn_x_mean[i]) * "
        "flinn_x_inv_std[i];",
        "    flinn_alpha_net(cols, a);",
        "    flinn_beta_net(cols, raw);",
        "    {",
        *("    " + line for line in _gain_lines(model, num)),
        "    }",
        *(_gamma_lines(m) if model.gamma_form else []),
        *coupling_lines(model, w),
        f"    for (int j = 0; j < {m}; ++j) {{",
        "        flinn_real acc = flinn_v_off[j];",
        f"        for (int i = 0; i < {n}; ++i) acc += flinn_gain[j * {n} + i] * cols[i];",
        f"        for (int l = 0; l < {m}; ++l) acc += flinn_k_i[j * {m} + l] * q[l];",
        "        v[j] = acc;",
        "    }",
        f"    for (int r = 0; r < {m}; ++r)",
        f"        for (int c = 0; c < {m}; ++c) beta[r * {m} + c] = flinn_u_std[r] * "
        f"g[r * {m} + c];",
        f"    for (int r = 0; r < {m}; ++r) {{",
        "        flinn_real acc = 0;",
        f"        for (int c = 0; c < {m}; ++c) acc += beta[r * {m} + c] * v[c];",
        "        u_raw[r] = a[r] * flinn_u_std[r] + flinn_u_mean[r] + acc;",
        "        u[r] = u_raw[r] > flinn_lo[r] ? u_raw[r] : flinn_lo[r];",
        "        u[r] = u[r] < flinn_hi[r] ? u[r] : flinn_hi[r];",
        "    }",
        *_integrator_lines(m, c, num),
        *_fault_lines(n, m),
        "}",
        _ONE_INPUT if m == 1 else "",
        "void flinn_controller_batch(int batch, const flinn_real *x, const flinn_real *q,",
        "                            flinn_real *u, flinn_real *q_next, int *x_outside,",
        "                            int *u_outside, int *saturated) {",
        "    for (int k = 0; k < batch; ++k)",
        f"        {'flinn_controller' if m > 1 else 'flinn_law'}(x + k * FLINN_N, "
        "q + k * FLINN_M, u + k * FLINN_M, q_next + k * FLINN_M,",
        "            x_outside + k * FLINN_N, u_outside + k * FLINN_M, saturated + k * FLINN_M);",
        "}",
        "",
    ]
    return "\n".join(lines)
