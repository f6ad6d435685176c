"""The integrated outputs of a multi-input model: given by the user, lent by a built-in
system, or inferred from the logs.

A controller on the learned linearization integrates one state per input, the output
``y_i`` whose steady value fixes an equilibrium (an arm's joint angles). Which states those
are depends on the order of the logged columns, so the model's chain order is no guide:
``(q1, q2, q1', q2')`` and ``(q1, q1', q2, q2')`` have the same chains, with the angles at
``(0, 1)`` and at ``(0, 2)``.

Inference. A least-squares fit of the one-step increments ``x[k+1] - x[k]`` on ``x[k]``,
``u[k]`` (plus quadratic and cubic terms of ``x``, so a smooth nonlinearity does not leak
into the input's coefficient) gives the sampled ``(A_d, B_d)``. Undoing the zero-order hold
to second order, ``B_c = (I - (A_d - I) / 2) B_d / dt``, leaves in ``B_c`` only the input's
*direct* effect on each state's rate: a state two integrators from the input gets
``dt^2 / 2`` of it through the hold, which this removes. A state is driven directly where
the input explains a clear share of its rate (a gap of at least :data:`GAP` between the
driven and the undriven shares); every other state is fed by the state that dominates its
rate in ``A_c``. Following these links from each driven state up gives one chain per
input, and the state at the top of each chain, the response of the highest order, is its
output. Where the shares show no clear gap, a state has no dominant feeder, or the links do
not form one chain per input, flinn refuses and says what to pass.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..data import Dataset
from ..errors import ConfigError
from ..systems import get_system

__all__ = ["GAP", "OutputChoice", "choose_outputs", "infer_outputs", "resolve_outputs"]

#: Least ratio between the smallest share of a directly driven state's rate and the largest
#: share of an undriven one (measured: >= 100 on the two-link arm at 20-200 Hz, >= 200 on
#: the mixed chains, both with and without measurement noise).
GAP = 5.0
#: Least ratio between the largest and the second-largest feeder of an undriven state's rate.
FEEDER_GAP = 2.0
#: Least share of each input's spread that the states do not explain. Below it (closed-loop
#: logs with little dither) the input's effect cannot be told from the states': on the
#: two-link test plant under state feedback, 1% dither (0.9% apart from the states) with
#: 1e-3 measurement noise gave wrong outputs; 10% dither (7%) gave the right ones or a
#: refusal.
MIN_EXCITATION = 0.03
#: Largest believable direct share: a fit that puts several times a state's whole rate on
#: the input is not reading the plant.
MAX_SHARE = 2.0
#: At most this many samples enter the fit (evenly spaced over the data): plenty for the
#: few dozen coefficients, and the fit stays a fraction of a second.
MAX_SAMPLES = 200_000


@dataclass(frozen=True)
class OutputChoice:
    """The states a controller integrates (one per input), and how they were chosen.

    Attributes:
        outputs: one state index per input.
        how: ``"given"``, ``"system NAME"`` or ``"inferred from the data"``.
        chains: for inferred outputs, each chain's states from the output down to the
            directly driven state (same order as ``outputs``); else None.
        shares: for inferred outputs, each state's share of its rate that the input drives
            directly ``(n,)``; else None.
    """

    outputs: tuple[int, ...]
    how: str
    chains: tuple[tuple[int, ...], ...] | None = None
    shares: tuple[float, ...] | None = None

    def describe(self, state_names: Sequence[str]) -> str:
        """One line for the log: ``outputs q1, q2 (inferred from the data: chains ...)``."""
        names = ", ".join(state_names[i] for i in self.outputs)
        line = f"integrated outputs: {names} ({self.how}"
        if self.chains is not None:
            shown = ", ".join(" <- ".join(state_names[i] for i in c) + " <- u" for c in self.chains)
            line += f": {shown}"
        return line + "); change with --outputs"

    def to_json(self, state_names: Sequence[str]) -> dict:
        """The record kept in the run folder's ``source.json``."""
        record: dict = {
            "states": [state_names[i] for i in self.outputs],
            "indices": list(self.outputs),
            "how": self.how,
        }
        if self.chains is not None:
            record["chains"] = [[state_names[i] for i in c] for c in self.chains]
        return record


def resolve_outputs(
    spec: Sequence[str | int], state_names: Sequence[str], m: int
) -> tuple[int, ...]:
    """State indices for ``spec``: state names, indices, or digit strings (``"0"``).

    ConfigError, naming ``outputs``, for an unknown name, an index out of range, a
    repeated state or a count other than ``m``.
    """
    names = list(state_names)
    indices = []
    for item in spec:
        if isinstance(item, str) and item in names:
            indices.append(names.index(item))
        elif (isinstance(item, str) and item.isascii() and item.isdigit()) or _is_int(item):
            index = int(item)
            if not 0 <= index < len(names):
                raise ConfigError(
                    f"outputs: state index {index} is out of range 0..{len(names) - 1}"
                )
            indices.append(index)
        else:
            raise ConfigError(f"outputs: {item!r} is not a state of the data ({', '.join(names)})")
    if len(indices) != m or len(set(indices)) != len(indices):
        raise ConfigError(f"outputs: give {m} distinct states (one per input), got {list(spec)}")
    return tuple(indices)


def choose_outputs(
    dataset: Dataset,
    given: Sequence[str | int] | None = None,
    recorded: Sequence[int] | None = None,
    infer: bool = True,
    system: str | None = None,
) -> OutputChoice | None:
    """The outputs of a model of ``dataset`` (None where none applies).

    ``given`` (names or indices, the config's ``outputs`` or ``--outputs``) comes first
    (it replaces ``recorded``: an edited config file, a fine-tuned model), then ``recorded``
    (the ``[model]`` table's ``outputs``), then a built-in system's ``output_states`` when
    the data (or else ``system``, the built-in the logs came from) name one, then, if
    ``infer``, :func:`infer_outputs`. One input: None (the controller integrates ``x1``)
    unless given, recorded, or inferred as another state from the logs of a plant that is
    not built in (:func:`_single_output`).
    """
    if dataset.m == 1 and given is None and recorded is None:
        known = dataset.system or system
        return _single_output(dataset) if infer and not known else None
    if given is not None:
        return OutputChoice(resolve_outputs(given, dataset.state_names, dataset.m), "given")
    if recorded is not None:
        return OutputChoice(tuple(recorded), "given")
    name = dataset.system or system
    lent = _system_outputs(dataset, name)
    if lent is not None:
        return OutputChoice(lent, f"system {name}")
    return infer_outputs(dataset) if infer else None


def _single_output(dataset: Dataset) -> OutputChoice | None:
    """The inferred output of one-input logs where it is not ``x1`` (two tanks logged as
    ``(h1, h2)``: the pumped level first, the output second); None where it is ``x1`` or
    the logs do not decide it, so that the controller integrates ``x1`` as before."""
    try:
        choice = infer_outputs(dataset)
    except ConfigError:
        return None
    return None if choice.outputs == (0,) else choice


def _system_outputs(dataset: Dataset, name: str | None) -> tuple[int, ...] | None:
    """The ``output_states`` of the built-in multi-input system ``name``, if it is one and
    the data's states are its states, in its order."""
    if not name:
        return None
    try:
        system = get_system(name)
    except KeyError:
        return None
    outputs = tuple(getattr(system, "output_states", ()) or ())
    if getattr(system, "m", 1) != dataset.m or getattr(system, "n", 0) != dataset.n:
        return None
    if tuple(system.state_names) != dataset.state_names:  # other columns, another order
        return None
    return outputs if len(outputs) == dataset.m else None


def infer_outputs(dataset: Dataset) -> OutputChoice:
    """The integrated outputs of ``dataset``'s plant, from its one-step increments.

    See the module's docstring for the method. ConfigError, in one line that says what to
    pass, where the data do not decide it.
    """
    n, m = dataset.n, dataset.m
    if m == n:  # every state is its own chain of one
        return OutputChoice(
            tuple(range(n)), "inferred from the data", tuple((i,) for i in range(n))
        )
    fit = _continuous_fit(dataset)
    if fit.excitation.min() < MIN_EXCITATION:
        spread = ", ".join(f"u{j + 1} {e:.1%}" for j, e in enumerate(fit.excitation))
        return _refuse(dataset, f"the inputs follow the states: apart from them they vary {spread}")
    shares = fit.shares
    if shares.max() > MAX_SHARE:
        return _refuse(dataset, f"the fit is not consistent: shares {_shares(dataset, shares)}")
    order = np.argsort(shares)[::-1]
    ratios = shares[order[:-1]] / np.maximum(shares[order[1:]], 1e-300)
    split = int(np.argmax(ratios)) + 1
    driven = sorted(int(i) for i in order[:split])
    if ratios[split - 1] < GAP or len(driven) != m:
        return _refuse(
            dataset, f"the input's direct shares of the rates are {_shares(dataset, shares)}"
        )
    weight = np.abs(fit.a_c) * fit.x_scale[None, :] / fit.rate_scale[:, None]
    feeder = {}
    for a in range(n):
        if a in driven:
            continue
        row = weight[a].copy()
        row[a] = 0.0
        first, second = np.sort(row)[::-1][:2]
        if not first > FEEDER_GAP * second:
            return _refuse(dataset, f"no one state drives {dataset.state_names[a]}")
        feeder[a] = int(np.argmax(row))
    chains = _chains(driven, feeder, n)
    if chains is None:
        return _refuse(dataset, "the states do not form one chain per input")
    chains.sort(key=lambda c: (-len(c), c[0]))  # the longer chains first, as the model's
    return OutputChoice(
        tuple(c[0] for c in chains),
        "inferred from the data",
        tuple(tuple(c) for c in chains),
        tuple(float(s) for s in shares),
    )


def _chains(driven: list[int], feeder: dict[int, int], n: int) -> list[list[int]] | None:
    """Each driven state's chain, from its top down to it; None unless the links form
    exactly one path per driven state over all ``n`` states."""
    above: dict[int, list[int]] = {}
    for a, b in feeder.items():
        above.setdefault(b, []).append(a)
    chains = []
    for root in driven:
        chain = [root]
        while chain[-1] in above:
            if len(above[chain[-1]]) != 1 or len(chain) > n:
                return None
            chain.append(above[chain[-1]][0])
        chains.append(chain[::-1])
    covered = sorted(i for c in chains for i in c)
    return chains if covered == list(range(n)) else None


@dataclass(frozen=True)
class _Fit:
    """The continuous-time reading of the one-step fit (float64 arrays).

    ``a_c (n, n)``; ``shares (n,)``: the input's direct share of each state's rate;
    ``rate_scale (n,)``, ``x_scale (n,)``: standard deviations of the rates and states;
    ``excitation (m,)``: the share of each input's spread that the states do not explain
    (near 0 in closed-loop logs with little dither, where ``B`` cannot be told from ``A``).
    """

    a_c: np.ndarray
    shares: np.ndarray
    rate_scale: np.ndarray
    x_scale: np.ndarray
    excitation: np.ndarray


def _continuous_fit(dataset: Dataset) -> _Fit:
    """The least-squares fit of the module's docstring, over (at most MAX_SAMPLES) samples."""
    x0 = np.concatenate([t.x[:-1] for t in dataset])
    dx = np.concatenate([t.x[1:] - t.x[:-1] for t in dataset])
    u = np.concatenate([t.u[:-1] for t in dataset]).reshape(len(x0), -1)
    if len(x0) > MAX_SAMPLES:
        keep = np.linspace(0, len(x0) - 1, MAX_SAMPLES).astype(int)
        x0, dx, u = x0[keep], dx[keep], u[keep]
    n, m, dt = dataset.n, dataset.m, dataset.dt
    x_scale = _scale(x0.std(axis=0))
    u_scale = _scale(u.std(axis=0))
    z = (x0 - x0.mean(axis=0)) / x_scale
    uc = u - u.mean(axis=0)
    state_terms = np.hstack([z, _nonlinear_terms(z), np.ones((len(z), 1))])
    explained, *_ = np.linalg.lstsq(state_terms, uc, rcond=None)
    excitation = (uc - state_terms @ explained).std(axis=0) / u_scale
    features = np.hstack([z, uc / u_scale, state_terms[:, n:]])
    coef, *_ = np.linalg.lstsq(features, dx, rcond=None)
    d = (coef[:n] / x_scale[:, None]).T  # A_d - I
    b_d = (coef[n : n + m] / u_scale[:, None]).T
    b_c = (b_d - d @ b_d / 2) / dt
    rate_scale = _scale(dx.std(axis=0) / dt)
    return _Fit(
        a_c=(d - d @ d / 2) / dt,
        shares=(uc @ b_c.T).std(axis=0) / rate_scale,
        rate_scale=rate_scale,
        x_scale=x_scale,
        excitation=excitation,
    )


def _nonlinear_terms(z: np.ndarray) -> np.ndarray:
    """Products of pairs (up to 12 states) and cubes of the standardised states."""
    n = z.shape[1]
    terms = [z**3]
    if n <= 12:
        pairs = list(itertools.combinations_with_replacement(range(n), 2))
        terms.append(np.stack([z[:, i] * z[:, j] for i, j in pairs], axis=1))
    else:
        terms.append(z**2)
    return np.hstack(terms)


def _scale(std: np.ndarray) -> np.ndarray:
    """Standard deviations with a constant column's 0 replaced (it then divides nothing)."""
    return np.where(std > 0, std, 1.0)


def _shares(dataset: Dataset, shares: np.ndarray) -> str:
    return ", ".join(f"{name} {s:.2g}" for name, s in zip(dataset.state_names, shares, strict=True))


def _refuse(dataset: Dataset, reason: str) -> OutputChoice:
    example = " ".join(dataset.state_names[:: max(1, dataset.n // dataset.m)][: dataset.m])
    raise ConfigError(
        f"cannot tell the {dataset.m} integrated outputs from the data ({reason}): pass "
        f"--outputs with one state name per input (e.g. --outputs {example}), or outputs "
        "in the config"
    )


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
