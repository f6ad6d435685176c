"""Linear parts of the model: an always-invertible layer W z + b, and the learned pair (A, B)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor, nn

from ..brunovsky import block_brunovsky, brunovsky_zoh
from ..errors import ArgumentError

if TYPE_CHECKING:  # python-control imports matplotlib: load it only when used
    import control

__all__ = [
    "CLOSED_FORM_MAX_STEPS",
    "DiscreteLinearModel",
    "InvertibleLinear",
    "block_length",
    "kronecker_columns",
    "brunovsky_zoh",
]


class InvertibleLinear(nn.Module):
    """``z_bar = W z + b`` with ``W = P L U`` invertible for every parameter value.

    ``P`` is a fixed permutation (a buffer, identity by default), ``L`` unit lower
    triangular, ``U`` upper triangular with diagonal ``sign * exp(log_diag)``, so
    ``det W = det P * prod(sign) * exp(sum(log_diag))`` is never 0 for finite parameters.
    Only the free entries are parameters (strictly-triangular parts stored as vectors), so
    no parameter is dead. The inverse uses two triangular solves, never a general inverse.
    Initialised to the identity.

    Shapes: ``forward`` and ``inverse`` map ``(..., n) -> (..., n)``.
    """

    def __init__(self, n: int) -> None:
        super().__init__()
        if n < 1:
            raise ArgumentError(f"n must be >= 1, got {n}")
        self.n = n
        rows, cols = torch.tril_indices(n, n, offset=-1)
        self.register_buffer("_lower_index", torch.stack([rows, cols]), persistent=False)
        self.register_buffer("_upper_index", torch.stack([cols, rows]), persistent=False)
        self.register_buffer("permutation", torch.eye(n))
        self.register_buffer("sign", torch.ones(n))
        k = n * (n - 1) // 2
        self.lower = nn.Parameter(torch.zeros(k))
        self.upper = nn.Parameter(torch.zeros(k))
        self.log_diag = nn.Parameter(torch.zeros(n))
        self.bias = nn.Parameter(torch.zeros(n))

    def factors(self) -> tuple[Tensor, Tensor, Tensor]:
        """``(P, L, U)``, each ``(n, n)``, with ``W = P @ L @ U``."""
        n, dtype, device = self.n, self.log_diag.dtype, self.log_diag.device
        zeros = torch.zeros(n, n, dtype=dtype, device=device)
        eye = torch.eye(n, dtype=dtype, device=device)
        lower = eye + zeros.index_put(tuple(self._lower_index), self.lower)
        # eye * d, not torch.diag(d): the same matrix, and ONNX can export it.
        upper = eye * (self.sign * torch.exp(self.log_diag)) + zeros.index_put(
            tuple(self._upper_index), self.upper
        )
        return self.permutation, lower, upper

    @property
    def weight(self) -> Tensor:
        """``W``, shape ``(n, n)``."""
        p, lower, upper = self.factors()
        return p @ lower @ upper

    def log_abs_det(self) -> Tensor:
        """``log|det W|`` (a scalar tensor), ``sum(log_diag)``."""
        return self.log_diag.sum()

    def forward(self, z: Tensor) -> Tensor:
        """``W z + b`` for ``z`` of shape ``(..., n)``."""
        return z @ self.weight.T + self.bias

    def inverse(self, z_bar: Tensor) -> Tensor:
        """``W^{-1} (z_bar - b)`` by triangular solves; ``(..., n) -> (..., n)``."""
        p, lower, upper = self.factors()
        shape = z_bar.shape
        rhs = p.T @ (z_bar - self.bias).reshape(-1, self.n).T  # (n, K)
        y = torch.linalg.solve_triangular(lower, rhs, upper=False, unitriangular=True)
        z = torch.linalg.solve_triangular(upper, y, upper=True)
        return z.T.reshape(shape)


def _powers(a: Tensor, m: int) -> Tensor:
    """``[A^0, A^1, ..., A^m]`` of shape ``(m + 1, n, n)`` in ``ceil(log2 m)`` batched matmuls."""
    p = torch.stack([torch.eye(a.shape[0], dtype=a.dtype, device=a.device), a])
    while p.shape[0] < m + 1:
        # p holds A^0..A^k; A^k @ [A^1..A^k] appends A^(k+1)..A^(2k).
        p = torch.cat([p, p[-1] @ p[1:]])
    return p[: m + 1]


#: Horizons up to this many steps use the single-block closed form: measured fastest for
#: training windows (benchmarks/RESULTS.md), and its ``(m, m, n)`` Toeplitz tensor is small.
CLOSED_FORM_MAX_STEPS = 256


def block_length(m: int) -> int:
    """The block length :meth:`DiscreteLinearModel.response` uses for ``m`` steps.

    ``m`` itself (one block, the closed form) up to :data:`CLOSED_FORM_MAX_STEPS`; beyond,
    about ``sqrt(m)`` (between 64 and 256), which balances the ``O(m L n)`` work inside the
    blocks against the ``m / L`` sequential carry steps.
    """
    if m <= CLOSED_FORM_MAX_STEPS:
        return max(int(m), 1)
    return min(max(math.isqrt(m - 1) + 1, 64), 256)


def _toeplitz(impulse: Tensor) -> Tensor:
    """``T[k, j] = impulse[k - j]`` for ``j <= k``, else 0: ``(L, n) -> (L, L, n)``."""
    steps = impulse.shape[0]
    lag = torch.arange(steps, device=impulse.device)
    lag = lag[:, None] - lag[None, :]
    return torch.where((lag >= 0)[..., None], impulse[lag.clamp(min=0)], 0.0)


def _forced(powers: Tensor, b: Tensor, steps: int) -> Tensor:
    """The lower-triangular Toeplitz tensor of the impulse response ``A^i B`` over ``steps``
    steps, ``(steps, steps m, n)``: entry ``[k, j m + q]`` is ``A^(k-j) b_q`` for ``j <= k``.

    The inputs' axis is folded into the steps' one, so that for one input this is the
    ``(steps, steps, n)`` tensor and the products below are those of one chain, bit for bit.
    """
    n, m = b.shape
    impulse = (powers[:steps] @ b).transpose(1, 2).reshape(steps, m * n)
    return _toeplitz(impulse).reshape(steps, steps * m, n)


def _closed_form(a: Tensor, b: Tensor, z0: Tensor, v: Tensor) -> Tensor:
    """All ``steps`` at once: ``z0`` ``(batch, n)``, ``v`` ``(batch, steps, m)``, ``b``
    ``(n, m)``; returns ``(batch, steps, n)``."""
    batch, steps, m = v.shape
    powers = _powers(a, steps)
    free = torch.einsum("kij,bj->bki", powers[1:], z0)
    toeplitz = _forced(powers, b, steps)
    return free + torch.einsum("kjn,bj->bkn", toeplitz, v.reshape(batch, steps * m))


def _blocked(a: Tensor, b: Tensor, z0: Tensor, v: Tensor, block: int) -> Tensor:
    """:func:`_closed_form` in blocks of ``block`` steps, the state carried across blocks."""
    batch, steps, m = v.shape
    count = -(-steps // block)
    # Zero inputs after the last step only change states after it, which are cut off below.
    v = torch.nn.functional.pad(v, (0, 0, 0, count * block - steps))
    v = v.reshape(batch, count, block * m)
    powers = _powers(a, block)  # A^0 .. A^L
    # The response of every block from a zero state at its start, all blocks at once.
    forced = torch.einsum("kjn,bcj->bckn", _forced(powers, b, block), v)  # (batch, count, L, n)
    a_block = powers[block]
    starts = [z0]
    for c in range(count - 1):
        starts.append(starts[-1] @ a_block.T + forced[:, c, -1])
    start = torch.stack(starts, dim=1)  # (batch, count, n): z at each block's first step
    free = torch.einsum("kij,bcj->bcki", powers[1:], start)
    return (free + forced).reshape(batch, count * block, -1)[:, :steps]


def kronecker_columns(indices: Sequence[int]) -> list[tuple[int, int]]:
    """The ``(power j, input q)`` of the columns ``A^j b_q``, ``j < k_q``, that span the
    controllability matrix of a pair with controllability indices ``(k_1, ..., k_m)``,
    grouped by input: ``[(0, 0), (1, 0), ..., (k_1 - 1, 0), (0, 1), ...]`` (n in all)."""
    return [(j, q) for q, k in enumerate(indices) for j in range(k)]


class DiscreteLinearModel(nn.Module):
    """The learned discrete-time linear system ``z[k+1] = A z[k] + B v[k]``.

    Parametrisation (why not learn ``A``, ``B`` entries directly): the entries of the
    discretised chain span powers of ``dt`` (``B_d[0] = dt^4/24 ~ 3e-11`` for n = 4 at
    5 ms), so an optimiser step of fixed size (Adam moves every entry by about ``lr``)
    would mean wildly different things per entry: ``1e-3`` on ``B_d[0]`` multiplies it by
    ~``4e7``, and on a diagonal entry of ``A_d`` it moves a pole by ``lr / dt`` = 1 /s per
    step at 1 ms. Instead the parameters are *continuous-time* perturbations::

        A_c = N + rate_scale * delta_a,    B_c = e_n + rate_scale * delta_b,
        A = expm(A_c dt),    B = dt phi1(A_c dt) B_c        (exact zero-order hold)

    with ``N`` the shift matrix and ``delta_a``, ``delta_b`` initialised to zero, so the
    initial ``(A, B)`` is exactly the Brunovsky ZOH pair. A unit step in any entry of
    ``delta_a`` changes the continuous-time rate ``A_c[i, j]`` by ``rate_scale`` (1/s),
    the same physical meaning for every entry whatever ``dt`` and ``n``; to first order it
    moves every entry of ``A`` by ``rate_scale * dt``, while the small higher-order ZOH
    entries (``dt^k / k!``) follow consistently instead of being overwritten. Every
    ``A = expm(X)`` near the identity is reachable (matrix ``exp`` is a local
    diffeomorphism there), so nothing the paper's free ``A_theta`` would learn for a
    sampled physical system is lost. A bonus: ``det A = exp(dt * trace A_c)`` exactly.
    (The alternative ``A = A0 + S * dA`` with per-entry scales ``S ~ |A0|`` keeps relative
    steps equal but cannot keep the ZOH entries consistent with each other, and has no
    natural scale for the entries where ``A0`` is 0.) With Adam at ``lr`` a step moves a
    rate by about ``lr * rate_scale`` per second; raise ``rate_scale`` to move ``A`` faster.

    Several inputs (``indices`` given, ``m = len(indices) >= 2``): ``N`` and ``e_n`` become
    the block Brunovsky pair of the controllability indices (:func:`flinn.brunovsky.
    block_brunovsky`, one chain of length ``k_q`` per input), ``delta_b`` is ``(n, m)``, and
    ``B`` is ``(n, m)``; the initial ``(A, B)`` is exactly
    :func:`flinn.brunovsky.block_brunovsky_zoh`. Inputs ``v`` then carry a trailing axis of
    ``m``. Without ``indices`` (or with ``(n,)``) the model is the single-input one above,
    the same code and numbers.

    Args:
        n: state dimension.
        dt: sampling period, seconds (> 0).
        rate_scale: continuous-time rate (1/s) per unit of parameter.
        indices: controllability indices ``(k_1, ..., k_m)`` summing to ``n``, or None
            (one input).

    """

    def __init__(
        self,
        n: int,
        dt: float,
        rate_scale: float = 1.0,
        indices: Sequence[int] | None = None,
    ) -> None:
        super().__init__()
        if n < 1:
            raise ArgumentError(f"n must be >= 1, got {n}")
        if not (math.isfinite(dt) and dt > 0):
            raise ArgumentError(f"dt must be a positive number of seconds, got {dt}")
        if not (math.isfinite(rate_scale) and rate_scale > 0):
            raise ArgumentError(f"rate_scale must be > 0, got {rate_scale}")
        self.n, self.dt, self.rate_scale = n, float(dt), float(rate_scale)
        if indices is not None:
            indices = tuple(int(k) for k in indices)
            block_brunovsky(indices, n)  # ArgumentError unless positive and summing to n
        self.indices: tuple[int, ...] = (n,) if indices is None else indices
        self.m = len(self.indices)
        shift, e_n = (
            torch.from_numpy(m).to(torch.get_default_dtype())
            for m in block_brunovsky(self.indices, n)
        )
        self.register_buffer("_shift", shift, persistent=False)
        # e at each chain's end, (n, m); one input keeps its (n,) vector, as delta_b (n,)
        # keeps the checkpoints of one input as they always were.
        self.register_buffer("_e_n", e_n[:, 0] if self.m == 1 else e_n, persistent=False)
        self.delta_a = nn.Parameter(torch.zeros(n, n))
        self.delta_b = nn.Parameter(torch.zeros(n) if self.m == 1 else torch.zeros(n, self.m))

    def continuous(self) -> tuple[Tensor, Tensor]:
        """Continuous-time ``(A_c, B_c)`` of shapes ``(n, n)`` and ``(n, m)``."""
        a_c = self._shift + self.rate_scale * self.delta_a
        b_c = self._e_n + self.rate_scale * self.delta_b
        return a_c, (b_c[:, None] if self.m == 1 else b_c)

    def _phi1(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(A_c, B_c, e^X, phi1(X))`` with ``X = A_c dt`` and ``phi1(X) = sum X^k / (k+1)!``.

        One ``matrix_exp`` of ``[[X, I], [0, 0]]``, whose top blocks are ``e^X`` and
        ``phi1(X)``; both are free of cancellation, unlike ``A - I`` formed from ``A``.
        """
        a_c, b_c = self.continuous()
        n = self.n
        eye = torch.eye(n, dtype=a_c.dtype, device=a_c.device)
        top = torch.cat([a_c * self.dt, eye], dim=1)
        e = torch.linalg.matrix_exp(torch.cat([top, torch.zeros_like(top)], dim=0))
        return a_c, b_c, e[:n, :n], e[:n, n:]

    def ramp_matrix(self) -> Tensor:
        """``B1 = dt phi2(A_c dt) B_c``, ``(n, m)``, with ``phi2(X) = sum X^k / (k+2)!``: the
        response at the sample's end to an input that ramps from 0 to 1 over it,
        ``int_0^dt e^(A_c (dt - s)) B_c s / dt ds`` (a first-order hold). One
        ``matrix_exp`` of ``[[X, I, 0], [0, 0, I], [0, 0, 0]]``, whose top-right block is
        ``phi2(X)``."""
        a_c, b_c = self.continuous()
        n = self.n
        eye = torch.eye(n, dtype=a_c.dtype, device=a_c.device)
        zero = torch.zeros_like(eye)
        rows = [[a_c * self.dt, eye, zero], [zero, zero, eye], [zero, zero, zero]]
        e = torch.linalg.matrix_exp(torch.cat([torch.cat(r, dim=1) for r in rows], dim=0))
        return self.dt * (e[:n, 2 * n :] @ b_c)

    def matrices(self) -> tuple[Tensor, Tensor]:
        """Discrete ``(A, B)`` of shapes ``(n, n)`` and ``(n, m)``: ``A = e^X``,
        ``B = dt phi1(X) B_c`` (the exact zero-order hold), from one ``matrix_exp``."""
        _, b_c, a, phi1 = self._phi1()
        return a, self.dt * (phi1 @ b_c)

    @property
    def A(self) -> Tensor:  # noqa: N802 - the control-theory name
        """Discrete ``A``, shape ``(n, n)``."""
        return self.matrices()[0]

    @property
    def B(self) -> Tensor:  # noqa: N802
        """Discrete ``B``, shape ``(n, m)`` (``(n, 1)`` for one input)."""
        return self.matrices()[1]

    def step(self, z: Tensor, v: Tensor) -> Tensor:
        """One step ``A z + B v`` for ``z`` of shape ``(..., n)`` and ``v`` of shape ``(...)``
        (one input) or ``(..., m)``."""
        a, b = self.matrices()
        if self.m == 1:
            return z @ a.T + v[..., None] * b[:, 0]
        return z @ a.T + v @ b.T

    def response(
        self, z0: Tensor, v: Tensor, block: int | None = None, ramp: Tensor | None = None
    ) -> Tensor:
        """States ``z[1..m]`` from ``z[0] = z0`` under inputs ``v[0..m-1]``, without a time loop.

        ``z[k] = A^k z0 + sum_{j<k} A^(k-1-j) B v[j]``. Inside a block of ``L`` steps this is
        evaluated in parallel: the powers of ``A`` come from ``log2 L`` doublings and the
        forced part is one matmul with the ``(L, L, n)`` lower-triangular Toeplitz tensor of
        the impulse response ``A^i B``. Across blocks the state is carried, one ``A^L``
        product per block. Memory ``O(m L n)``, time ``O(m L n)`` plus ``m / L`` small carry
        steps; ``L >= m`` is the single-block closed form (memory ``O(m^2 n)``, the fastest
        for training windows).

        Args:
            z0: initial states, ``(batch, n)``.
            v: inputs, ``(batch, m)`` (here ``m`` counts steps); with several inputs
                ``(batch, m, inputs)``.
            block: the block length ``L`` (>= 1); ``None`` picks it from ``m``
                (:func:`block_length`).
            ramp: None (a zero-order hold of ``v``), or how much each ``v[k]`` rises over
                its sample, ``v``'s shape: ``z[k+1] = A z[k] + B v[k] + B1 ramp[k]`` with
                :meth:`ramp_matrix` ``B1`` (a first-order hold).

        Returns:
            ``(batch, m, n)``.
        """
        if self.m == 1 and v.ndim == 2:
            v = v[..., None]  # one input: (batch, steps) is (batch, steps, 1) inside
            ramp = None if ramp is None else ramp[..., None]
        if v.ndim != 3 or v.shape[-1] != self.m:
            raise ArgumentError(f"v must have shape (batch, steps, {self.m}), got {tuple(v.shape)}")
        a, b = self.matrices()
        if ramp is not None:
            if ramp.shape != v.shape:
                raise ArgumentError(
                    f"ramp must have v's shape {tuple(v.shape)}, got {tuple(ramp.shape)}"
                )
            # The ramp is a second input through B1: (v, ramp) through [B, B1].
            v, b = torch.cat([v, ramp], dim=-1), torch.cat([b, self.ramp_matrix()], dim=1)
        steps = v.shape[1]
        if block is None:
            block = block_length(steps)
        if isinstance(block, bool) or not isinstance(block, int) or block < 1:
            raise ArgumentError(f"block must be a positive int, got {block!r}")
        if block >= steps:
            return _closed_form(a, b, z0, v)
        return _blocked(a, b, z0, v, block)

    def controllability_matrix(self) -> Tensor:
        """``Gamma = [B, AB, ..., A^(n-1) B]``, shape ``(n, n m)`` (columns ``A^k b_q`` at
        ``k m + q``)."""
        a, b = self.matrices()
        return (_powers(a, self.n - 1) @ b).permute(1, 0, 2).reshape(self.n, self.n * self.m)

    def controllability_ratio(self) -> Tensor:
        """``|det Gamma| / |det Gamma_0|``: controllability relative to the initial chain.

        ``det Gamma_0 = +-dt^(n(n+1)/2)`` (``~1e-23`` for n = 4 at 5 ms) and the raw
        ``Gamma`` has condition number ~``1e8`` there: its float32 determinant is noise.
        Unit-triangular column operations turn ``Gamma`` into
        ``[B, (A-I)B, ..., (A-I)^(n-1)B]`` without changing its determinant, and with
        ``A - I = dt M``, ``B = dt b`` (``M = A_c phi1(X)``, ``b = phi1(X) B_c``, both free of
        cancellation) ``det Gamma = dt^(n(n+1)/2) det[b, Mb, ..., M^(n-1)b]``. The last
        matrix tends to the continuous-time ``[B_c, A_c B_c, ...]`` as ``dt -> 0``, is
        O(1) and well conditioned, and has ``|det| = 1`` for the chain; its ``|det|`` is the
        returned scalar tensor, accurate in float32.

        Several inputs, controllability indices ``(k_1, ..., k_m)``: the same, on the ``n``
        Kronecker columns ``A^j b_q``, ``j < k_q`` (:func:`kronecker_columns`), the columns
        the block chain's controllability rests on. Per input, unit-triangular operations
        turn them into ``(A - I)^j b_q = dt^(j+1) M^j b_q``, so ``|det|`` of the ``n x n``
        block ``[A^j b_q]`` is ``dt^(sum_q k_q (k_q + 1) / 2) |det[M^j b_q]|`` and the last
        determinant is the returned ratio: O(1), scale-free (independent of ``dt`` and of
        the units of ``v`` up to the gain that ``beta`` can absorb), 1 for the initial
        block chain (its matrix is a permutation of unit-triangular chain blocks), 0
        exactly when those ``n`` columns lose rank. For ``m = 1`` it is the formula above.
        The full ``[B, ..., A^(n-1) B]`` (``n x n m``) is not used: its extra columns carry
        higher powers of ``dt``, and any volume of it would mix those scales.
        """
        a_c, b_c, _, phi1 = self._phi1()
        m, b = a_c @ phi1, phi1 @ b_c  # (n, n), (n, m)
        powers = _powers(m, max(self.indices) - 1)  # M^0 .. M^(k_max - 1)
        columns = [powers[j] @ b[:, q] for j, q in kronecker_columns(self.indices)]
        # det rounds by memory layout: each case keeps the one its numbers always had.
        square = torch.stack(columns).T if self.m == 1 else torch.stack(columns, dim=1)
        ratio = torch.linalg.det(square).abs()
        # A model that starts from a prior's chain in scaled coordinates (FLNet with a
        # prior) registers its start's ratio here, so that 1 is again the start.
        reference = getattr(self, "ratio_reference", None)
        return ratio if reference is None else ratio / reference

    def det_A(self) -> Tensor:  # noqa: N802
        """``det A = exp(dt * trace A_c)`` (exact for the ZOH parametrisation), a scalar."""
        return torch.exp(self.dt * torch.trace(self.continuous()[0]))

    def eigenvalues(self) -> list[list[float]]:
        """Eigenvalues of ``A`` as ``[[re, im], ...]`` (JSON-ready), largest magnitude first."""
        with torch.no_grad():
            eig = np.linalg.eigvals(self.matrices()[0].detach().cpu().double().numpy())
        eig = eig[np.argsort(-np.abs(eig), kind="stable")]
        return [[float(e.real), float(e.imag)] for e in eig]

    def to_state_space(self) -> control.StateSpace:
        """``control.StateSpace(A, B, I, 0, dt)`` in float64 (output = the full state z)."""
        with torch.no_grad():
            a, b = (t.detach().cpu().double().numpy() for t in self.matrices())
        import control

        return control.StateSpace(a, b, np.eye(self.n), np.zeros((self.n, self.m)), self.dt)
