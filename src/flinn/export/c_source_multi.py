"""The exported controller of a model with ``m >= 2`` inputs as one C99 source file.

The law of :class:`~flinn.export.graph_multi.MultiControllerGraph` in the style of
:mod:`flinn.export.c_source` (same header, dense layers and coupling code), with arrays for
the inputs and the integrators::

    void flinn_controller(const flinn_real x[FLINN_N], const flinn_real q[FLINN_M],
                          flinn_real u[FLINN_M], flinn_real q_next[FLINN_M],
                          int x_outside[FLINN_N], int u_outside[FLINN_M],
                          int saturated[FLINN_M]);

    void flinn_controller_batch(int batch, const flinn_real *x, const flinn_real *q, ...);

``beta = diag(std_u) P L D U`` is built from the gain network's ``m^2`` outputs as
:class:`~flinn.models.input_gain.InvertibleGain` lays them out; ``K`` is folded through
phi's final linear layer in float64 (``v = off + G c + K_i q`` with ``G = K W``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ArgumentError
from .c_source import Writer, assemble, coupling_lines, header
from .numpy_runtime import NumpyModel, safe_input

__all__ = ["MULTI_LAW", "multi_c_controller_source"]

MULTI_LAW = """ *   z      = phi(x)                                        (n)
 *   v      = v_eq + K (z - z_eq) + K_i q                   (m), K (m, n), K_i (m, m)
 *   u_raw  = alpha(x) + beta(x) v,  u = clip(u_raw)        (m), beta (m, m)
 *   q_next = q + dt (x[outputs] - x_eq[outputs])           one integrator per output,
 *            except that integrator i holds where its increment would push a clipped
 *            input further out"""


def multi_c_controller_source(
    model: NumpyModel, constants: dict[str, Any], real: str = "float"
) -> str:
    """C99 source of an ``m``-input controller with these constants (see the module doc).

    Args:
        model: the exported model's numbers.
        constants: the controller's constants
            (:func:`~flinn.export.graph_multi.multi_controller_constants`).
        real: the C floating type, "float" or "double".
    """
    if model.m < 2:
        raise ArgumentError("a single-input model's C export is c_source.c_controller_source")
    writer = Writer(real)
    body = _body(model, constants, writer)
    return assemble(writer, header(model, constants, real, MULTI_LAW), body)


def _gain_lines(model: NumpyModel, num: Any) -> list[str]:
    """Statements giving ``g`` = P L D U (m x m, row-major) from the raw outputs ``raw``."""
    m, k = model.m, model.m * (model.m - 1) // 2
    eps = num(model.eps1)
    lines = [
        f"    flinn_real d[{m}], lower[{m * m}] = {{0}}, upper[{m * m}] = {{0}}, ldu[{m * m}];",
        f"    for (int i = 0; i < {m}; ++i) {{",
        "        d[i] = raw[i];",
        f"        if (!(d[i] >= {eps} || d[i] <= -{eps})) d[i] = d[i] >= 0 ? {eps} : -{eps};",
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


def _body(model: NumpyModel, c: dict[str, Any], w: Writer) -> str:
    n, m, num = model.n, model.m, w.number
    K, K_i = np.asarray(c["K"], np.float64), np.asarray(c["K_i"], np.float64)  # noqa: N806
    w.array("flinn_gain", (K @ model.W).ravel())  # (m, n): v = off + G cols + K_i q
    w.array("flinn_v_off", np.asarray(c["v_eq"]) + K @ (model.bias - np.asarray(c["z_eq"])))
    w.array("flinn_k_i", K_i.ravel())
    w.array("flinn_x_mean", model.x_mean)
    w.array("flinn_x_inv_std", 1.0 / model.x_std)
    w.array("flinn_u_mean", model.u_mean)
    w.array("flinn_u_std", model.u_std)
    w.array("flinn_lo", c["u_bounds"][0])
    w.array("flinn_hi", c["u_bounds"][1])
    w.array("flinn_u_safe", safe_input(*c["u_bounds"]))
    w.array("flinn_u_min", c["u_min"])
    w.array("flinn_u_max", c["u_max"])
    w.array("flinn_x_min", c["x_min"])
    w.array("flinn_x_max", c["x_max"])
    w.array("flinn_y_eq", [c["x_eq"][i] for i in c["outputs"]])
    outputs = ", ".join(str(int(i)) for i in c["outputs"])
    w.network("flinn_alpha_net", model.alpha_net.layers)
    w.network("flinn_beta_net", model.beta_net.layers)
    gamma = (
        [
            f"    for (int r = 0; r < {m}; ++r) {{",
            "        flinn_real acc = 0;",
            f"        for (int j = 0; j < {m}; ++j) acc += g[r * {m} + j] * a[j];",
            "        a_gamma[r] = -flinn_u_mean[r] / flinn_u_std[r] - acc;",
            "    }",
            f"    for (int r = 0; r < {m}; ++r) a[r] = a_gamma[r];",
        ]
        if model.gamma_form
        else []
    )
    integrate = (
        f"""    for (int i = 0; i < {m}; ++i) {{
        const flinn_real err = x[flinn_outputs[i]] - flinn_y_eq[i];
        int wind = 0;
        for (int j = 0; j < {m}; ++j) {{
            flinn_real bk = 0; /* (beta K_i)[j][i] */
            for (int l = 0; l < {m}; ++l) bk += beta[j * {m} + l] * flinn_k_i[l * {m} + i];
            const flinn_real push = bk * err;
            wind |= (u_raw[j] > flinn_hi[j] && push > 0) || (u_raw[j] < flinn_lo[j] && push < 0);
        }}
        q_next[i] = wind ? q[i] : q[i] + {num(c["dt"])} * err;
    }}
"""
        if c["integral"]
        else f"    for (int i = 0; i < {m}; ++i) q_next[i] = 0;\n"
    )
    lines = [
        "void flinn_controller(const flinn_real x[FLINN_N], const flinn_real q[FLINN_M],",
        "                      flinn_real u[FLINN_M], flinn_real q_next[FLINN_M],",
        "                      int x_outside[FLINN_N], int u_outside[FLINN_M],",
        "                      int saturated[FLINN_M]) {",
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
        *gamma,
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
        integrate.rstrip("\n"),
        "    int faulty = 0;",
        f"    for (int i = 0; i < {n}; ++i) {{",
        "        x_outside[i] = !(x[i] >= flinn_x_min[i] && x[i] <= flinn_x_max[i]);",
        "        faulty |= !isfinite(x[i]);",
        "    }",
        f"    for (int r = 0; r < {m}; ++r) faulty |= isnan(u_raw[r]) || !isfinite(q[r]);",
        f"    for (int r = 0; r < {m}; ++r) {{",
        "        u_outside[r] = faulty || u_raw[r] < flinn_u_min[r] || u_raw[r] > flinn_u_max[r];",
        "        saturated[r] = faulty || u[r] != u_raw[r];",
        "        if (faulty) { /* a dropped sensor: the safe input, the integrators kept */",
        "            u[r] = flinn_u_safe[r];",
        "            q_next[r] = isfinite(q[r]) ? q[r] : 0;",
        "        }",
        "    }",
        "}",
        "",
        "void flinn_controller_batch(int batch, const flinn_real *x, const flinn_real *q,",
        "                            flinn_real *u, flinn_real *q_next, int *x_outside,",
        "                            int *u_outside, int *saturated) {",
        "    for (int k = 0; k < batch; ++k)",
        "        flinn_controller(x + k * FLINN_N, q + k * FLINN_M, u + k * FLINN_M,",
        "                         q_next + k * FLINN_M, x_outside + k * FLINN_N,",
        "                         u_outside + k * FLINN_M, saturated + k * FLINN_M);",
        "}",
        "",
    ]
    return "\n".join(lines)
