"""Small dense quadratic programs and the solvers made for MPC that solve them.

``minimize 0.5 x' H x + f' x  subject to  lb <= x <= ub,  lower <= C x <= upper``

One problem form, three well-kept solvers behind one call (:func:`solve_qp`): DAQP (a dual
active-set method for small dense problems, the default), OSQP (ADMM, sparse) and proxsuite's
ProxQP (dense augmented Lagrangian). They are the optional extra ``flinn[mpc]``; the module
imports only numpy and the standard library until a solver is asked for, so it can be copied
to a target with the numpy runtime.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["QP_SOLVERS", "QPSolution", "QuadraticProgram", "SolverMissing", "solve_qp"]

#: The solvers :func:`solve_qp` knows, the default first.
QP_SOLVERS = ("daqp", "osqp", "proxsuite")
_MODULES = {"daqp": "daqp", "osqp": "osqp", "proxsuite": "proxsuite"}
#: What an infinite bound is handed to a solver as (DAQP and OSQP take >= 1e30 as none).
_BIG = 1e30


class SolverMissing(ImportError):
    """The QP solver is not installed (the optional extra ``flinn[mpc]``)."""


@dataclass(frozen=True)
class QuadraticProgram:
    """``min 0.5 x'Hx + f'x`` s.t. ``lb <= x <= ub`` and ``lower <= C x <= upper``.

    Attributes:
        H: float64 ``(nv, nv)``, symmetric positive definite.
        f: float64 ``(nv,)``.
        lb, ub: float64 ``(nv,)`` simple bounds (``+-inf`` where none).
        C: float64 ``(nc, nv)`` general rows (``nc`` may be 0).
        lower, upper: float64 ``(nc,)``.
    """

    H: np.ndarray
    f: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    C: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def nv(self) -> int:
        """Number of variables."""
        return int(self.f.shape[0])


@dataclass(frozen=True)
class QPSolution:
    """What a solve gave: ``x`` (NaN where it failed), whether it is optimal, the solver's
    status word, its multipliers (for a warm start), and the wall and CPU (this thread's)
    time of the call, seconds: on a shared machine the wall time includes waiting for a core.
    """

    x: np.ndarray
    ok: bool
    status: str
    dual: np.ndarray | None
    seconds: float
    cpu_seconds: float = float("nan")


def _solver_module(name: str):  # type: ignore[no-untyped-def]
    if name not in _MODULES:
        raise ValueError(f"solver must be one of {', '.join(QP_SOLVERS)}, got {name!r}")
    try:
        return importlib.import_module(_MODULES[name])
    except ImportError:
        raise SolverMissing(
            f"the QP solver {name!r} is not installed: pip install 'flinn[mpc]' (or {name})"
        ) from None


def _finite(b: np.ndarray) -> np.ndarray:
    return np.clip(b, -_BIG, _BIG)


def _daqp(mod, qp: QuadraticProgram, x0, dual0):  # type: ignore[no-untyped-def]
    upper = _finite(np.concatenate([qp.ub, qp.upper]))
    lower = _finite(np.concatenate([qp.lb, qp.lower]))
    sense = np.zeros(upper.shape[0], dtype=np.int32)
    kwargs = {} if dual0 is None or dual0.shape != upper.shape else {"dual_start": dual0}
    x, _, flag, info = mod.solve(
        np.ascontiguousarray(qp.H), qp.f, np.ascontiguousarray(qp.C), upper, lower, sense, **kwargs
    )
    status = {
        1: "optimal",
        2: "soft-optimal",
        -1: "infeasible",
        -2: "cycling",
        -3: "unbounded",
        -4: "iteration-limit",
        -5: "nonconvex",
        -6: "initial-set",
    }
    ok = flag in (1, 2)
    return np.asarray(x), ok, status.get(int(flag), f"exitflag {flag}"), np.asarray(info["lam"])


def _osqp(mod, qp: QuadraticProgram, x0, dual0):  # type: ignore[no-untyped-def]
    from scipy import sparse

    a = sparse.csc_matrix(np.vstack([np.eye(qp.nv), qp.C]))
    solver = mod.OSQP()
    solver.setup(
        sparse.triu(sparse.csc_matrix(qp.H), format="csc"),
        qp.f,
        a,
        _finite(np.concatenate([qp.lb, qp.lower])),
        _finite(np.concatenate([qp.ub, qp.upper])),
        verbose=False,
        eps_abs=1e-8,
        eps_rel=1e-8,
        polishing=True,
    )
    if x0 is not None:
        solver.warm_start(x=x0, y=dual0 if dual0 is not None else None)
    res = solver.solve()
    status = str(res.info.status)
    ok = status in ("solved",)
    return np.asarray(res.x), ok, status, np.asarray(res.y)


def _proxsuite(mod, qp: QuadraticProgram, x0, dual0):  # type: ignore[no-untyped-def]
    # The simple bounds as rows and the cost scaled to |H| <= 1: ProxQP 0.8 called feasible
    # MPC problems with a large H primal infeasible after two iterations (measured in
    # benchmarks/bench_mpc_solvers.py); the scale does not move the minimiser.
    scale = 1.0 / max(float(np.abs(qp.H).max()), 1e-300)
    res = mod.proxqp.dense.solve(
        qp.H * scale,
        qp.f * scale,
        None,
        None,
        np.vstack([np.eye(qp.nv), qp.C]),
        np.clip(np.concatenate([qp.lb, qp.lower]), -1e20, 1e20),
        np.clip(np.concatenate([qp.ub, qp.upper]), -1e20, 1e20),
        x=x0,
        eps_abs=1e-9,
        eps_rel=0.0,
    )
    status = str(res.info.status).rsplit(".", 1)[-1]
    ok = status == "PROXQP_SOLVED"
    return np.asarray(res.x), ok, status, None


_BACKENDS = {"daqp": _daqp, "osqp": _osqp, "proxsuite": _proxsuite}


def solve_qp(
    qp: QuadraticProgram,
    solver: str = "daqp",
    x0: np.ndarray | None = None,
    dual0: np.ndarray | None = None,
) -> QPSolution:
    """Solve ``qp`` with ``solver`` (one of :data:`QP_SOLVERS`), warm-started from ``x0`` and
    the multipliers ``dual0`` of an earlier solve where the solver takes them.

    Never raises for a hard problem: an infeasible or failed solve comes back with
    ``ok=False`` and ``x`` all NaN. Raises :class:`SolverMissing` (one line) when the solver
    is not installed.
    """
    mod = _solver_module(solver)
    start, cpu = time.perf_counter(), time.thread_time()
    try:
        x, ok, status, dual = _BACKENDS[solver](mod, qp, x0, dual0)
    except (ValueError, ArithmeticError, RuntimeError) as exc:  # a solver's own refusal
        x, ok, status, dual = np.full(qp.nv, np.nan), False, f"error: {exc}", None
    seconds, cpu = time.perf_counter() - start, time.thread_time() - cpu
    ok = ok and x.shape == (qp.nv,) and bool(np.isfinite(x).all())
    if not ok:
        x = np.full(qp.nv, np.nan)
    return QPSolution(x=x, ok=ok, status=status, dual=dual, seconds=seconds, cpu_seconds=cpu)
