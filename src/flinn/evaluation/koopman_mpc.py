"""Koopman MPC: linear MPC on flinn's EDMDc peer, with the learned MPC's QP.

A fitted :class:`~flinn.evaluation.peers.EDMDc` predicts ``psi[k+1] = K psi[k] + L u[k]``
with ``psi(x) = [s, features(s), 1]``, ``s = (x - mean) / std``. Without its constant the
lifted state is ``z = psi(x)[:-1]`` (``n_z``), and the model is linear in ``z`` and in ``u``:

    z[k+1] = A z[k] + B u[k] + c,    x = mean + C z,   C = [diag(std), 0],

with ``A = K[:-1, :-1]``, ``B = L[:-1]``, ``c = K[:-1, -1]``. That is the learned MPC's
lifted model with ``alpha = 0``, ``beta = I`` (the input limits are exact along the whole
horizon) and a linear read-out (the state limits are exact in the model), so
:class:`~flinn.feedback.mpc_core.MPCCore` runs it unchanged: the same condensed QP and
solver, the same stage cost in the plant's units, the same disturbance estimate and target,
the same fallback. The terminal weight and the fallback's gains come from the Riccati
equation of the model's linearisation in ``x`` at ``x_eq``, ``x+ = mean + C (A psi'(x_eq) x
+ B u + ...)`` (the lifted pair's own Riccati solution is ill-conditioned: its modes beyond
``x`` are barely controllable), mapped to ``z`` through ``C``.
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np
import torch

from ..errors import ControlError
from ..feedback.mpc import MPCFlags, mpc_settings
from ..feedback.mpc_core import LQRDesign, MPCCore, MPCSettings, MPCStep
from .peers.dictionaries import Dictionary

__all__ = ["KOOPMAN_GRID", "KoopmanMPC", "KoopmanMaps", "fit_koopman", "lifted_model"]


class KoopmanMaps:
    """An EDMDc dictionary as the maps :class:`MPCCore` reads, float64 numpy batched over
    the first axis: ``phi (B, n) -> (B, n_z)``, ``phi_inverse (B, n_z) -> (B, n)``,
    ``alpha_beta`` ``(0 (B, m), I (B, m, m))``, ``readout_jacobian`` ``(B, n, n_z)``."""

    def __init__(self, dictionary: Dictionary, m: int) -> None:
        self.dictionary, self.m, self.n = dictionary, int(m), dictionary.n
        self.nz = dictionary.size - 1
        self._c = np.zeros((self.n, self.nz))
        self._c[:, : self.n] = np.diag(dictionary.std)

    def phi(self, x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.dictionary.lift(torch.as_tensor(x, dtype=torch.float64))[:, :-1].numpy()

    def phi_inverse(self, z: np.ndarray) -> np.ndarray:
        return self.dictionary.mean + z[:, : self.n] * self.dictionary.std

    def alpha_beta(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        batch = x.shape[0]
        return np.zeros((batch, self.m)), np.broadcast_to(np.eye(self.m), (batch, self.m, self.m))

    def readout_jacobian(self, x: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self._c, (x.shape[0], self.n, self.nz))

    @property
    def readout(self) -> np.ndarray:
        """``C`` ``(n, n_z)``: ``x = mean + C z``."""
        return self._c.copy()

    def lift_jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d z / d x`` at one state ``x`` ``(n,)``: ``(n_z, n)``."""

        def lift(point: torch.Tensor) -> torch.Tensor:
            return self.dictionary.lift(point[None])[0, :-1]

        jac = torch.autograd.functional.jacobian(lift, torch.as_tensor(x, dtype=torch.float64))
        return jac.numpy()


def lifted_model(peer: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A (n_z, n_z), B (n_z, m), c (n_z,))`` of a fitted EDMDc peer, its constant
    feature dropped (see the module docstring)."""
    if getattr(peer, "K", None) is None or getattr(peer, "dictionary", None) is None:
        raise ControlError("Koopman MPC needs a fitted EDMDc peer (fit it first)")
    k = np.asarray(peer.K, dtype=np.float64)
    b = np.asarray(peer.L, dtype=np.float64).reshape(len(k), -1)
    return k[:-1, :-1].copy(), b[:-1].copy(), k[:-1, -1].copy()


def _design(maps: KoopmanMaps, a: np.ndarray, b: np.ndarray, s: MPCSettings) -> LQRDesign:
    """Terminal weight and gains from the x-space linearisation at ``x_eq`` (per sample,
    and lifted to one move of ``s.period`` samples), mapped to ``z`` through ``C``."""
    c = maps.readout
    a_x = c @ a @ maps.lift_jacobian(s.x_eq)
    b_x = c @ b
    powers = [np.eye(len(a_x))]
    for _ in range(s.period):
        powers.append(a_x @ powers[-1])
    a_move, b_move = powers[-1], sum(powers[:-1]) @ b_x
    try:
        k_move, p_move, _ = control.dlqr(a_move, b_move, s.Q, s.R)
        k_dt, _, _ = control.dlqr(a_x, b_x, s.Q, s.R)
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise ControlError(f"Koopman MPC design failed at x_eq: {exc}") from None
    return LQRDesign(c.T @ p_move @ c, -np.asarray(k_move) @ c, -np.asarray(k_dt) @ c)


class KoopmanMPC:
    """Linear MPC on a fitted EDMDc peer: ``reset(batch)``, ``u = ctrl(x)`` every :attr:`dt`
    (``(batch,)``, ``(batch, m)`` for several inputs), :attr:`last_step` and
    :attr:`last_flags` as :class:`~flinn.feedback.mpc.MPCController`'s.

    Args:
        peer: a fitted :class:`~flinn.evaluation.peers.EDMDc` (or ``LiftedEDMDc``).
        dt: the sample period its training pairs were taken at, s.
        horizon_s, Q, R, x_limits, x_eq, period, disturbance_time, solver: as
            :class:`~flinn.feedback.mpc.MPCController`'s.
        u_bounds: the input limits ``(lo, hi)``, numbers or ``(m,)``.
        outputs: the ``m`` state indices held offset-free (default ``0`` for one input).
    """

    def __init__(
        self,
        peer: Any,
        dt: float,
        horizon_s: float,
        Q: Any,  # noqa: N803
        R: Any,  # noqa: N803
        u_bounds: tuple[Any, Any],
        x_limits: Any = None,
        x_eq: Any = None,
        period: float | None = None,
        *,
        outputs: tuple[int, ...] | None = None,
        disturbance_time: float = 0.5,
        solver: str = "daqp",
    ) -> None:
        a, b, c = lifted_model(peer)
        self.m = b.shape[1]
        outs = (0,) if outputs is None and self.m == 1 else outputs
        if outs is None or len(outs) != self.m:
            raise ControlError(f"outputs must name {self.m} state indices, got {outputs!r}")
        self.maps = KoopmanMaps(peer.dictionary, self.m)
        self.n, self.dt = self.maps.n, float(dt)
        self.settings = mpc_settings(
            self.n, self.dt, horizon_s, Q, R, u_bounds, x_limits, x_eq, period,
            tuple(int(i) for i in outs), disturbance_time, solver,
        )  # fmt: skip
        try:
            design = _design(self.maps, a, b, self.settings)
            self.core = MPCCore(self.maps, a, b, self.settings, offset=c, design=design)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ControlError(f"Koopman MPC design failed: {exc}") from None
        self.last_step: MPCStep | None = None
        self.last_flags: MPCFlags | None = None

    @property
    def moves(self) -> int:
        """Moves in the horizon."""
        return self.settings.moves

    def reset(self, batch: int | None = None) -> None:
        """Forget every loop; ``None``: the next call sets the batch size."""
        self.core.reset(batch)
        self.last_step = self.last_flags = None

    def __call__(self, x: Any) -> np.ndarray:
        """The input to hold over the next sample for states ``x`` ``(batch, n)``."""
        xa = np.asarray(torch.as_tensor(x).detach().cpu().to(torch.float64))
        if xa.ndim != 2 or xa.shape[1] != self.n:
            raise ControlError(f"x must have shape (batch, {self.n}), got {xa.shape}")
        step = self.core.step(xa)
        self.last_step = step
        s = self.settings
        tol = 1e-9 * (1.0 + np.abs(step.u))
        saturated = (step.u <= s.u_lo + tol) | (step.u >= s.u_hi - tol)
        u = step.u if self.m > 1 else step.u[:, 0]
        self.last_flags = MPCFlags(
            x_outside=np.zeros(xa.shape, dtype=bool),
            u_outside=np.zeros(u.shape, dtype=bool),
            saturated=saturated if self.m > 1 else saturated[:, 0],
            fallback=step.fallback,
        )
        return u.copy()


#: The dictionaries Koopman MPC's EDMDc chooses from: 6 of the peer's default 24 (each
#: candidate's validation rollouts take about a minute on C3's 1200 trajectories on a loaded
#: machine). The 24-candidate search on the C1 control-recipe run chose one of these (RBF,
#: 50 centres, width 2, ridge 1e-8), so on C1 both searches give the same model.
KOOPMAN_GRID: tuple[dict[str, Any], ...] = (
    {"dictionary": "poly", "degree": 2, "ridge": 1e-6},
    {"dictionary": "poly", "degree": 3, "ridge": 1e-6},
    *(
        {"dictionary": "rbf", "centers": c, "width": w, "seed": 0, "ridge": 1e-8}
        for c in (50, 100)
        for w in (1.0, 2.0)
    ),
)


def fit_koopman(train: Any, seed: int = 0, log: Any = None, grid: Any = KOOPMAN_GRID) -> Any:
    """flinn's lifted EDMDc peer (``edmdc-lifted``: the lifted vector propagated linearly, as
    the MPC predicts) fit on ``train``, its dictionary chosen from ``grid`` (None: the
    peer's default) on a validation split of it (a fifth of the trajectories, ``seed``: as
    :func:`~flinn.evaluation.peers.evaluate_peers` splits). ``log`` gets the search's
    lines."""
    from .peers import make_peer

    fit_part, validation = train.split(0.2, seed) if train.num_trajectories > 1 else (train, None)
    return make_peer("edmdc-lifted", grid=grid).fit(fit_part, validation, log)
