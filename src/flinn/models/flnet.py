"""The whole learnable feedback linearisation: alpha, beta, phi and the linear pair (A, B)."""

from __future__ import annotations

import copy
import dataclasses
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn

from ..errors import ArgumentError, ConfigError, DataError
from .coupling import InvertibleMap
from .input_gain import InvertibleGain, signed_floor
from .linear import DiscreteLinearModel
from .mlp import MLP
from .normalization import Normalizer
from .prior import PriorMaps, prior_gains, prior_inverse, prior_phi

if TYPE_CHECKING:  # python-control imports matplotlib: load it only when used
    import control

__all__ = ["FLNet", "ModelConfig", "Rollout", "default_indices"]

_DOMAIN = ("x_min", "x_max", "u_min", "u_max")


def _default_domain(module: nn.Module, state_dict: dict, prefix: str, *args: Any) -> None:
    """Load-state-dict pre-hook: a state dict without the training domain (saved before it
    was stored) loads with the domain unknown, ``+-inf``, instead of failing ``strict``."""
    for name in _DOMAIN:
        state_dict.setdefault(prefix + name, getattr(module, name).detach().clone())


_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_FLOAT_MAX = torch.finfo(torch.float64).max
#: "alpha-beta": the alpha network gives alpha, v = (u - alpha) / beta (the paper's main form).
#: "gamma-beta": it gives gamma = -alpha / beta, v = u / beta + gamma (Remark 3's two-stage
#: training, where gamma is learned on zero-input data and then held fixed).
INPUT_FORMS = ("alpha-beta", "gamma-beta")
#: How Algorithm 1 holds ``v`` over a sample (:attr:`ModelConfig.input_hold`).
INPUT_HOLDS = ("zoh", "foh")
#: The fields a single-input model leaves out of its stored description (their defaults), so
#: that its checkpoints are exactly those written before there were several inputs.
MULTI_INPUT_FIELDS = {"inputs": 1, "indices": None, "outputs": None}
#: Left out of the stored description at its default too: a model without a prior is stored
#: exactly as before priors existed.
OPTIONAL_FIELDS = {**MULTI_INPUT_FIELDS, "prior": None, "input_hold": None}
#: Bound on the prior model's log-correction of beta: ``beta = beta_prior exp(d)``, ``|d| < 5``.
_LOG_GAIN_BOUND = 5.0


def default_indices(n: int, m: int) -> tuple[int, ...]:
    """Controllability indices of ``m`` chains over ``n`` states, as equal as possible, the
    longer chains first: ``default_indices(5, 2) == (3, 2)``, ``default_indices(3, 2) ==
    (2, 1)``. This is the generic case: a controllable pair whose ``B`` has full column rank
    has these indices for almost every ``(A, B)`` (the Kronecker indices of a generic pair
    differ by at most one)."""
    if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= n:
        raise ArgumentError(f"the number of inputs must be an int in [1, n = {n}], got {m!r}")
    q, r = divmod(n, m)
    return (q + 1,) * r + (q,) * (m - r)


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of an :class:`FLNet`; ``dataclasses.asdict`` of it is JSON-ready.

    Attributes:
        alpha_hidden: hidden widths of the alpha network.
        beta_hidden: hidden widths of the beta network.
        coupling_hidden: hidden widths of every ``(s_i, t_i)`` network of phi.
        blocks: coupling blocks in phi.
        s_bound: bound on the coupling log-scales ``|s_i|``.
        eps1: floor on the beta network's output magnitude, ``|beta| >= eps1 * std(u)``.
            beta's scale is free (rescaling beta rescales v) and the network output starts
            near 1, so 1e-3 never binds a reasonable solution while keeping
            ``|v| <= ~1e3 |u~ - a|``.
        rate_scale: continuous-time rate (1/s) per unit of the ``(A, B)`` parameters; None
            (default) means ``1 / dt``, so one unit moves a discrete entry of A by about 1
            and Adam's 1e-3 steps can reach the fast stable poles the paper learned (0.75 at
            1 ms is -288 /s) in hundreds of steps rather than hundreds of thousands.
        input_form: what the alpha network represents, see :data:`INPUT_FORMS`.
        dtype: ``"float32"`` (default) or ``"float64"``.
        inputs: the number of inputs ``m`` (default 1, the paper's model; at most ``n``).
        indices: controllability indices ``(k_1, ..., k_m)`` of the target block chain, one
            positive int per input summing to ``n`` (checked by :class:`FLNet`, which knows
            ``n``); None (default): :func:`default_indices`, as equal as possible, the longer
            chains first. With one input the chain is ``(n,)`` whatever is given here.
        outputs: for ``inputs >= 2``, the state index of each input's output ``y_i``, the
            state a controller integrates (the first state of chain i, e.g. the joint angles
            ``(0, 1)`` of an arm with states ``(q1, q2, q1', q2')``); None (default): the
            states in chain order, ``(0, k_1, k_1 + k_2, ...)``. Training sets it from a
            built-in system's ``output_states`` when the data name one.
        prior: None (default), or how to rebuild the nominal model whose feedback
            linearization the learned maps correct (``"nominal:c1"``, or
            ``"file:<path>:<NAME>:sha256:<hex>"``; ``flinn.training.prior`` reads it). Such a
            model is built with the prior's maps (``FLNet(n, dt, config, prior=maps)``).
            One input only, ``input_form = "alpha-beta"``.
        input_hold: how Algorithm 1 (:meth:`FLNet.rollout`: training's L1, validation,
            ``flinn evaluate``) holds ``v`` over each sample. ``"zoh"`` (the paper's):
            ``v[k]`` from the measured ``x[k]``, held. None (default): ``"zoh"`` here;
            training sets ``"foh"`` for a run with a prior (``flinn.training.prior``),
            and stores what it chose. ``"foh"``: a ramp from
            ``v[k]`` to ``v(x[k+1], u[k])``, the same input at the step's measured end
            state, integrated exactly through the chain (``B1 = dt phi2(A_c dt) B_c``). On
            data that hold ``u`` (every sampled plant), the true ``v(t)`` moves with ``x``
            over the sample; the ramp follows it to second order where the hold is first.
            The controller, the one-step term L5 and every export are the same for both.

    A single-input configuration is stored (:meth:`to_dict`, checkpoints) without ``inputs``,
    ``indices`` and ``outputs``, exactly as before they existed.
    """

    alpha_hidden: tuple[int, ...] = (64, 64)
    beta_hidden: tuple[int, ...] = (64, 64)
    coupling_hidden: tuple[int, ...] = (64, 64)
    blocks: int = 1
    s_bound: float = 1.0
    eps1: float = 1e-3
    rate_scale: float | None = None
    dtype: str = "float32"
    input_form: str = "alpha-beta"
    inputs: int = 1
    indices: tuple[int, ...] | None = None
    outputs: tuple[int, ...] | None = None
    prior: str | None = None
    input_hold: str | None = None

    def __post_init__(self) -> None:
        for name in ("alpha_hidden", "beta_hidden", "coupling_hidden"):
            widths = getattr(self, name)
            if not isinstance(widths, (list, tuple)) or not all(
                isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths
            ):
                raise ConfigError(
                    f"ModelConfig.{name} must be a sequence of positive ints, got {widths!r}"
                )
            object.__setattr__(self, name, tuple(widths))  # JSON gives lists
        if not isinstance(self.blocks, int) or isinstance(self.blocks, bool) or self.blocks < 1:
            raise ConfigError(f"ModelConfig.blocks must be an int >= 1, got {self.blocks!r}")
        for name in ("s_bound", "eps1", "rate_scale"):
            value = getattr(self, name)
            if name == "rate_scale" and value is None:
                continue
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not number or not 0 < value <= _FLOAT_MAX:  # a huge int: no float
                raise ConfigError(f"ModelConfig.{name} must be a positive number, got {value!r}")
        if not isinstance(self.input_form, str) or self.input_form not in INPUT_FORMS:
            raise ConfigError(
                f"ModelConfig.input_form must be one of {INPUT_FORMS}, got {self.input_form!r}"
            )
        if self.input_hold is not None and (
            not isinstance(self.input_hold, str) or self.input_hold not in INPUT_HOLDS
        ):
            raise ConfigError(
                f"ModelConfig.input_hold must be None or one of {INPUT_HOLDS}, "
                f"got {self.input_hold!r}"
            )
        if not isinstance(self.dtype, str) or self.dtype not in _DTYPES:
            raise ConfigError(
                f"ModelConfig.dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}"
            )
        if not isinstance(self.inputs, int) or isinstance(self.inputs, bool) or self.inputs < 1:
            raise ConfigError(f"ModelConfig.inputs must be an int >= 1, got {self.inputs!r}")
        if self.indices is not None:
            ks = self.indices
            if not isinstance(ks, (list, tuple)) or not all(
                isinstance(k, int) and not isinstance(k, bool) and k >= 1 for k in ks
            ):
                raise ConfigError(
                    f"ModelConfig.indices must be None or a sequence of positive ints, got {ks!r}"
                )
            if len(ks) != self.inputs:
                raise ConfigError(
                    f"ModelConfig.indices has {len(ks)} entries but inputs = {self.inputs}: "
                    "one controllability index per input"
                )
            object.__setattr__(self, "indices", tuple(ks))  # JSON gives lists
        if self.outputs is not None:
            out = self.outputs
            if not isinstance(out, (list, tuple)) or not all(
                isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in out
            ):
                raise ConfigError(
                    f"ModelConfig.outputs must be None or a sequence of state indices, got {out!r}"
                )
            if len(out) != self.inputs or len(set(out)) != len(out):
                raise ConfigError(
                    f"ModelConfig.outputs needs {self.inputs} distinct state indices (one per "
                    f"input), got {list(out)}"
                )
            object.__setattr__(self, "outputs", tuple(out))
        if self.prior is not None:
            if not isinstance(self.prior, str) or not self.prior:
                raise ConfigError(
                    f"ModelConfig.prior must be None or a non-empty string, got {self.prior!r}"
                )
            if self.inputs != 1 or self.input_form != "alpha-beta":
                raise ConfigError(
                    "a prior is supported for one input and input_form = 'alpha-beta' only "
                    "(for now: not the two-stage strategy, not several inputs)"
                )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Rebuild from ``dataclasses.asdict(config)`` (or its JSON round trip)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"ModelConfig must be a table of fields, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(k if str(k).isidentifier() else repr(k) for k in set(data) - known)
        if unknown:
            raise ConfigError(f"ModelConfig has no field(s) {', '.join(unknown)}")
        return cls(**dict(data))

    def to_dict(self) -> dict[str, Any]:
        """``dataclasses.asdict(self)`` without the :data:`OPTIONAL_FIELDS` at their defaults
        (one input, no prior, no hold chosen): such a model is stored as it always was."""
        data = dataclasses.asdict(self)
        for name, default in OPTIONAL_FIELDS.items():
            if data[name] == default:
                del data[name]
        for name in ("indices", "outputs"):
            if data.get(name) is not None:
                data[name] = list(data[name])  # as JSON gives it back
        return data

    @property
    def torch_dtype(self) -> torch.dtype:
        """:attr:`dtype` as a ``torch.dtype``."""
        return _DTYPES[self.dtype]


@dataclass(frozen=True)
class Rollout:
    """Algorithm 1's prediction over a batch of windows.

    Attributes:
        x_hat: predicted states at steps 1..m, ``(batch, m, n)``.
        z: transformed states at steps 0..m, ``(batch, m + 1, n)``.
        v: new inputs at steps 0..m-1, ``(batch, m)``, or ``(batch, m, inputs)`` for a
            model with several inputs.
    """

    x_hat: Tensor
    z: Tensor
    v: Tensor


def _as_tensor(a: Any, name: str) -> Tensor:
    """``a`` as a tensor: a tensor as it is, a numpy array (or nested list) converted."""
    if isinstance(a, Tensor):
        return a
    try:
        return torch.as_tensor(a)
    except (TypeError, ValueError, RuntimeError):
        raise DataError(
            f"{name} must be a torch tensor or a numpy array, got {type(a).__name__}"
        ) from None


class FLNet(nn.Module):
    """A learnable feedback linearisation ``u = alpha(x) + beta(x) v``, ``z = phi(x)``,
    ``z[k+1] = A z[k] + B v[k]``.

    Where normalisation enters (all of it fixed by :meth:`from_data_statistics`):

    * networks see ``x~ = (x - mean_x) / std_x``;
    * ``phi(x) = INN(x~)`` and ``phi^{-1}(z) = mean_x + std_x * INN^{-1}(z)``: still an exact
      change of coordinates, and well scaled for states of very different sizes;
    * ``alpha = mean_u + std_u * a(x~)`` and ``beta = std_u * p(b(x~))``, so
      ``v = (u - alpha) / beta = (u~ - a) / p(b)`` lives in normalised-input units; the
      beta network's output bias starts at 1, so initially ``beta ~ std_u`` and ``v ~ u~``.

    Several inputs (``config.inputs = m >= 2``): ``u`` and ``v`` carry a trailing axis of
    ``m``; ``alpha(x)`` is ``(m,)``, ``alpha = mean_u + std_u * a(x~)`` per input;
    ``beta(x) = diag(std_u) P L D U`` is ``(m, m)``, from the ``m^2`` outputs of the beta
    network through :class:`~flinn.models.input_gain.InvertibleGain` (``|det| >= eps1^m``
    before the input scale), so ``v = beta^{-1} (u - alpha)`` is two triangular solves and a
    division; the diagonal outputs start at 1 (``beta ~ diag(std_u)``); ``(A, B)`` starts at
    the block chain of ``config.indices`` (:class:`DiscreteLinearModel`). ``phi`` is the
    same coupling INN. With one input every path below is the paper's, number for number.

    All public methods accept any float dtype/device and cast to the model's. Rebuild a saved
    model with ``FLNet(n, dt, ModelConfig.from_dict(asdict(config)))`` and ``load_state_dict``
    (the normalisers are buffers, so they are in the ``state_dict``).

    Args:
        n: state dimension.
        dt: sampling period of the data, seconds.
        config: architecture (defaults: :class:`ModelConfig`); a mapping is accepted.

    Example:
        >>> import torch
        >>> model = FLNet(2, 1e-3, ModelConfig(coupling_hidden=(8,), dtype="float64"))
        >>> x, u = torch.randn(5, 11, 2), torch.randn(5, 11)
        >>> model.predict(x, u).shape
        torch.Size([5, 10, 2])
    """

    def __init__(
        self,
        n: int,
        dt: float,
        config: ModelConfig | Mapping[str, Any] | None = None,
        *,
        prior: PriorMaps | None = None,
    ) -> None:
        super().__init__()
        if config is None:
            config = ModelConfig()
        elif not isinstance(config, ModelConfig):
            config = ModelConfig.from_dict(config)
        if not isinstance(n, numbers.Integral) or isinstance(n, bool) or n < 1:
            raise ArgumentError(f"n must be a positive state dimension, got {n!r}")
        if isinstance(dt, bool) or not (isinstance(dt, (int, float)) and 0 < dt <= _FLOAT_MAX):
            raise ArgumentError(f"dt must be a positive sampling period in seconds, got {dt!r}")
        self._n, self._dt, self._config = int(n), float(dt), config
        m = self._m = config.inputs
        if m > 1:
            self._indices = self._input_indices(config)
        self.x_norm = Normalizer(n)
        self.u_norm = Normalizer(m)
        self.alpha_net = MLP(n, m, config.alpha_hidden)
        self.beta_net = MLP(n, m * m, config.beta_hidden)
        if m > 1:
            self.gain = InvertibleGain(m, config.eps1)
        with torch.no_grad():
            # Start beta near +std_u: v then starts near the normalised input instead of
            # ~10x it (default-initialised outputs are ~0.1), and far from the eps1 floor.
            # With m inputs D starts near 1, L and U near the identity: beta near diag(std_u).
            bias = self.beta_net.net[-1].bias
            bias[:m].fill_(1.0)
            bias[m:].zero_()
        self.inn = InvertibleMap(n, config.blocks, config.coupling_hidden, config.s_bound)
        rate_scale = config.rate_scale if config.rate_scale is not None else 1.0 / dt
        indices = self._indices if m > 1 else None  # None: the single-input chain's own path
        self.linear = DiscreteLinearModel(n, dt, rate_scale, indices=indices)
        # The training domain (a controller's trust region): the box of the training states
        # and the range of the training inputs, set by from_data_statistics. +-inf until then,
        # and for checkpoints saved before these buffers existed (see _default_domain). The
        # input range of one input is a scalar, as it always was.
        u_shape = () if m == 1 else (m,)
        self.register_buffer("x_min", torch.full((n,), -torch.inf))
        self.register_buffer("x_max", torch.full((n,), torch.inf))
        self.register_buffer("u_min", torch.full(u_shape, -torch.inf))
        self.register_buffer("u_max", torch.full(u_shape, torch.inf))
        self.register_load_state_dict_pre_hook(_default_domain)
        # ModelConfig refuses a prior with several inputs.
        self.prior_maps = self._check_prior(prior) if m == 1 else None
        if self.prior_maps is not None:
            self._init_prior()
        self.to(config.torch_dtype)

    def _check_prior(self, prior: PriorMaps | None) -> PriorMaps | None:
        """``prior``, checked against :attr:`config` ``.prior`` and the state dimension."""
        spec = self._config.prior
        if spec is None and prior is not None:
            raise ArgumentError("prior maps given for a config without a prior (set its prior)")
        if spec is None:
            return None
        if prior is None:
            raise ConfigError(
                f"this model corrects the prior {spec!r}: build it with the prior's maps "
                "(flinn.training.prior.prior_maps; loading a checkpoint rebuilds them)"
            )
        if (getattr(prior, "n", None), getattr(prior, "m", None)) != (self._n, 1):
            raise ArgumentError(
                f"the prior has n = {getattr(prior, 'n', None)}, m = {getattr(prior, 'm', None)}"
                f"; this model has n = {self._n}, m = 1"
            )
        return prior

    def _init_prior(self) -> None:
        """The prior model's extra parts; every correction starts at exactly zero.

        ``z = INN(N_z(phi_prior(x)))`` with ``N_z`` scaling every prior coordinate by its
        training std and centring only the first (the chain's ``A e_1 = e_1``, so the
        shift commutes with it); ``a = a_prior + alpha_net``, ``b = p(b_prior exp(d))`` with
        ``d`` the beta network's bounded output; the (A, B) start is set by
        :meth:`from_data_statistics`, where the scales are known. The last layers of every
        network are zero, so the INN is the identity and the corrections are zero.
        """
        nets = [self.alpha_net, self.beta_net, *self.inn_nets()]
        with torch.no_grad():
            for net in nets:
                net.net[-1].weight.zero_()
                net.net[-1].bias.zero_()
            for block in self.inn.blocks:
                if self._n == 1:
                    block.constants.zero_()
        self.z_norm = Normalizer(self._n)
        self.register_buffer("v_scale", torch.ones(()))
        self.register_buffer("prior_delta_a", torch.zeros(self._n, self._n))
        self.register_buffer("prior_delta_b", torch.zeros(self._n))
        self.linear.register_buffer("ratio_reference", torch.ones(()))

    def inn_nets(self) -> list[MLP]:
        """The ``(s_i, t_i)`` networks of every coupling block of phi."""
        return [net for block in self.inn.blocks for net in block.nets]

    @property
    def has_prior(self) -> bool:
        """Whether the learned maps correct a prior's feedback linearization."""
        return self.prior_maps is not None

    def _input_indices(self, config: ModelConfig) -> tuple[int, ...]:
        """The controllability indices of a model with ``m = config.inputs >= 2`` inputs,
        its inputs and outputs checked against the ``n`` states."""
        n, m = self._n, config.inputs
        if m > n:
            raise ArgumentError(f"a model of {n} states cannot have {m} inputs (at most n)")
        indices = config.indices if config.indices is not None else default_indices(n, m)
        if sum(indices) != n:
            raise ArgumentError(
                f"controllability indices {indices} sum to {sum(indices)}, not to n = {n}"
            )
        if config.outputs is not None and max(config.outputs) >= n:
            raise ArgumentError(f"output state indices {config.outputs} must be below n = {n}")
        return tuple(indices)

    @property
    def n(self) -> int:
        """State dimension."""
        return self._n

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self._m

    @property
    def indices(self) -> tuple[int, ...]:
        """Controllability indices of the linear model's block chain (``(n,)`` for one input)."""
        return self.linear.indices

    @property
    def dt(self) -> float:
        """Sampling period, seconds."""
        return self._dt

    @property
    def config(self) -> ModelConfig:
        """The architecture this model was built with."""
        return self._config

    def with_outputs(self, outputs: tuple[int, ...]) -> FLNet:
        """A copy (same weights) whose controllers integrate the states ``outputs``, one
        per input: ``config.outputs`` is not part of the learned maps, only of their use."""
        config = dataclasses.replace(self._config, outputs=tuple(outputs))
        if max(config.outputs) >= self._n:
            raise ArgumentError(
                f"output state indices {config.outputs} must be below n = {self._n}"
            )
        twin = copy.deepcopy(self)
        twin._config = config
        return twin

    @property
    def A(self) -> Tensor:  # noqa: N802
        """Learned discrete ``A``, ``(n, n)``."""
        return self.linear.A

    @property
    def B(self) -> Tensor:  # noqa: N802
        """Learned discrete ``B``, ``(n, m)`` (``(n, 1)`` for one input)."""
        return self.linear.B

    def _cast(self, t: Tensor) -> Tensor:
        ref = self.linear.delta_a
        return t.to(dtype=ref.dtype, device=ref.device)

    def _check_state(self, x: Tensor, name: str = "x") -> Tensor:
        if x.shape[-1:] != (self._n,):
            raise DataError(f"{name} must have shape (..., {self._n}), got {tuple(x.shape)}")
        return self._cast(x)

    def _check_inputs(self, x: Tensor, u: Tensor, name: str) -> Tensor:
        """``u`` of shape ``x.shape[:-1] + (m,)`` (several inputs), cast."""
        if u.shape != (*x.shape[:-1], self._m):
            raise DataError(
                f"{name} must have shape {(*x.shape[:-1], self._m)} for x of shape "
                f"{tuple(x.shape)} and {self._m} inputs, got {tuple(u.shape)}"
            )
        return self._cast(u)

    def _gains_multi(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised ``a`` ``(..., m)`` and the raw gain outputs ``(..., m^2)``."""
        x_tilde = self.x_norm(x)
        a = self.alpha_net(x_tilde)
        raw = self.beta_net(x_tilde)
        if self._config.input_form == "gamma-beta":
            # v = beta^-1 u + gamma = B~^-1 (u~ - a) with a = u~(0) - B~ gamma, B~ = P L D U.
            u0 = -self.u_norm.mean / self.u_norm.std
            a = u0 - self.gain.apply(raw, a)
        return a, raw

    # -- the input transformation ------------------------------------------------------------

    def _gains(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised ``(a, p(b))`` of shapes ``(...)`` for states ``(..., n)``."""
        x_tilde = self.x_norm(x)
        if self.prior_maps is not None:
            return self._prior_gains(x, x_tilde)
        a = self.alpha_net(x_tilde)[..., 0]
        b = signed_floor(self.beta_net(x_tilde)[..., 0], self._config.eps1)
        if self._config.input_form == "gamma-beta":
            # The network gives gamma: v = u / beta + gamma = (u~ - a) / p(b) with
            # a = -mean_u / std_u - gamma p(b), so u = 0 gives v = gamma whatever beta is.
            u0 = -self.u_norm.mean[0] / self.u_norm.std[0]
            a = u0 - a * b
        return a, b

    def _prior_gains(self, x: Tensor, x_tilde: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised ``(a, p(b))``: the prior's ``alpha``, ``beta v_scale`` plus the
        corrections, so that zero corrections give ``v = v_prior / v_scale``."""
        alpha_p, beta_p = prior_gains(self.prior_maps, x)
        mean_u, std_u = self.u_norm.mean[0], self.u_norm.std[0]
        a = (alpha_p - mean_u) / std_u + self.alpha_net(x_tilde)[..., 0]
        d = self.beta_net(x_tilde)[..., 0]
        log_gain = _LOG_GAIN_BOUND * torch.tanh(d / _LOG_GAIN_BOUND)
        b = beta_p * (self.v_scale / std_u) * torch.exp(log_gain)
        return a, signed_floor(b, self._config.eps1)

    def alpha(self, x: Tensor) -> Tensor:
        """``alpha(x)`` in input units, ``(..., n) -> (...)`` (``(..., m)`` for m inputs)."""
        x = self._check_state(x)
        if self._m > 1:
            return self.u_norm.inverse(self._gains_multi(x)[0])
        return self.u_norm.inverse(self._gains(x)[0][..., None])[..., 0]

    def beta(self, x: Tensor) -> Tensor:
        """``beta(x)`` in input units per unit v, ``(..., n) -> (...)``.

        ``|beta| >= eps1 * std_u`` everywhere (``eps1`` itself before normalisation is set).
        For m inputs ``(..., n) -> (..., m, m)``, ``beta = diag(std_u) P L D U`` with
        ``|det beta| >= eps1^m prod(std_u)``.
        """
        x = self._check_state(x)
        if self._m > 1:
            return self.u_norm.std[:, None] * self.gain(self._gains_multi(x)[1])
        return self._gains(x)[1] * self.u_norm.std[0]

    def alpha_beta(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """``(alpha(x), beta(x))`` as :meth:`alpha` and :meth:`beta` give them, from one
        evaluation of the gain networks."""
        x = self._check_state(x)
        if self._m > 1:
            a, raw = self._gains_multi(x)
            return self.u_norm.inverse(a), self.u_norm.std[:, None] * self.gain(raw)
        a, b = self._gains(x)
        return self.u_norm.inverse(a[..., None])[..., 0], b * self.u_norm.std[0]

    def input_to_v(self, x: Tensor, u: Tensor) -> Tensor:
        """``v = (u - alpha(x)) / beta(x)`` for ``x`` ``(..., n)`` and ``u`` ``(...)``.

        For m inputs ``u`` and the result are ``(..., m)``: ``v = beta^{-1} (u - alpha)``
        by the gain's triangular solves (:meth:`InvertibleGain.solve`), never an inverse.
        """
        x = self._check_state(x)
        if self._m > 1:
            a, raw = self._gains_multi(x)
            return self.gain.solve(raw, self.u_norm(self._check_inputs(x, u, "u")) - a)
        a, b = self._gains(x)
        return (self.u_norm(self._cast(u)[..., None])[..., 0] - a) / b

    def _ramp_ends(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """``v(x[:, k], u[:, k])`` and ``v(x[:, k+1], u[:, k])`` for windows ``x`` ``(batch,
        m + 1, n)`` and ``u`` (checked and cast by :meth:`rollout`), from one evaluation of
        the gain networks on every state of the window."""
        un = self.u_norm(u[:, :-1] if self._m > 1 else u[:, :-1, None])
        if self._m > 1:
            a, raw = self._gains_multi(x)
            ends = [self.gain.solve(raw[:, s], un - a[:, s]) for s in (slice(-1), slice(1, None))]
        else:
            a, b = self._gains(x)
            ends = [(un[..., 0] - a[:, s]) / b[:, s] for s in (slice(-1), slice(1, None))]
        return ends[0], ends[1]

    def v_to_input(self, x: Tensor, v: Tensor) -> Tensor:
        """``u = alpha(x) + beta(x) v`` for ``x`` ``(..., n)`` and ``v`` ``(...)``
        (``(..., m)`` for m inputs)."""
        x = self._check_state(x)
        if self._m > 1:
            a, raw = self._gains_multi(x)
            return self.u_norm.inverse(a + self.gain.apply(raw, self._check_inputs(x, v, "v")))
        a, b = self._gains(x)
        return self.u_norm.inverse((a + b * self._cast(v))[..., None])[..., 0]

    # -- the change of coordinates -----------------------------------------------------------

    def phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, ``(..., n) -> (..., n)``; with a prior ``INN(N_z(phi_prior(x)))``."""
        x = self._check_state(x)
        if self.prior_maps is not None:
            return self.inn(self.z_norm(prior_phi(self.prior_maps, x)))
        return self.inn(self.x_norm(x))

    def phi_inverse(self, z: Tensor, guess: Tensor | None = None) -> Tensor:
        """``x = phi^{-1}(z)``, ``(..., n) -> (..., n)``.

        With a prior, ``phi_prior^{-1}`` is its Newton iteration (certified by its
        residual), started from ``guess`` (states broadcastable to ``z``; default the
        training states' mean); without one, the INN's exact inverse (``guess`` unused).
        """
        z = self._check_state(z, "z")
        if self.prior_maps is None:
            return self.x_norm.inverse(self.inn.inverse(z))
        w = self.z_norm.inverse(self.inn.inverse(z))
        start = self.x_norm.mean if guess is None else self._cast(guess)
        return prior_inverse(self.prior_maps, w, start)

    def _map_back(self, z: Tensor, x: Tensor) -> Tensor:
        """``phi^{-1}(z)`` for a rollout's ``z`` ``(batch, m, n)`` of windows ``x``.

        With a prior, Newton starts from the measured state of the same step, where it
        converges in one or two iterations; a point it does not settle from there is solved
        again from the window's first state, and that is its answer. Where ``phi_prior`` is
        a diffeomorphism (checked on the training states when training starts) its inverse
        is unique, so a converged point does not depend on where Newton started, and no
        prediction rests on a measured later state.
        """
        if self.prior_maps is None:
            return self.phi_inverse(z)
        w = self.z_norm.inverse(self.inn.inverse(z))
        return prior_inverse(self.prior_maps, w, self._cast(x[:, 1:]), self._cast(x[:, :1]))

    def prior_penalty(self, x: Tensor) -> Tensor:
        """Mean square of the corrections at states ``(..., n)``: the alpha and beta
        networks' outputs, the INN's ``|INN(w) - w|`` and ``(A_c, B_c)``'s distance from the
        prior's start (in parameter units). 0 for a model without a prior (a scalar)."""
        if self.prior_maps is None:
            return torch.zeros((), dtype=self.linear.delta_a.dtype)
        x = self._check_state(x)
        x_tilde = self.x_norm(x)
        w = self.z_norm(prior_phi(self.prior_maps, x))
        nets = self.alpha_net(x_tilde).square().mean() + self.beta_net(x_tilde).square().mean()
        inn = (self.inn(w) - w).square().mean()
        linear = (self.linear.delta_a - self.prior_delta_a).square().sum() + (
            self.linear.delta_b - self.prior_delta_b
        ).square().sum()
        return nets + inn + linear

    # -- prediction (Algorithm 1) ------------------------------------------------------------

    def rollout(
        self, x: Tensor, u: Tensor, block: int | None = None, hold: str | None = None
    ) -> Rollout:
        """Algorithm 1 over whole windows, without a loop over time.

        ``z[0] = phi(x[:, 0])``; ``v[k]`` from the *measured* ``x[:, k]``, ``u[:, k]``;
        ``z[k+1] = A z[k] + B v[k]``; ``x_hat[k] = phi^{-1}(z[k])`` for ``k = 1..m``.
        With ``hold = "foh"`` (default: :attr:`ModelConfig.input_hold`) ``v`` ramps over
        each sample to ``v(x[:, k+1], u[:, k])``: ``z[k+1] = A z[k] + B v[k] + B1 (v_end[k]
        - v[k])`` (:meth:`DiscreteLinearModel.response`'s ``ramp``).
        alpha/beta and ``phi^{-1}`` each run once on all ``batch * m`` points, and the
        linear recurrence is evaluated in closed form, in blocks of ``block`` steps for long
        horizons, so memory stays linear in m (:meth:`DiscreteLinearModel.response`).

        Args:
            x: measured states, ``(batch, m + 1, n)``.
            u: applied inputs, ``(batch, m + 1)``; the last one is not used. A model with
                several inputs takes ``(batch, m + 1, inputs)`` and gives ``v`` of shape
                ``(batch, m, inputs)``.
            block: block length of the linear recurrence; ``None`` (default) picks it from m.
            hold: ``"zoh"`` or ``"foh"``; None (default) the model's own.
        """
        hold = (self._config.input_hold or "zoh") if hold is None else hold
        if hold not in INPUT_HOLDS:
            raise ArgumentError(f"hold must be one of {INPUT_HOLDS}, got {hold!r}")
        x, u = _as_tensor(x, "x"), _as_tensor(u, "u")
        if x.ndim != 3 or x.shape[-1] != self._n or x.shape[1] < 2:
            raise DataError(
                f"x must have shape (batch, m + 1, {self._n}) with m >= 1, got {tuple(x.shape)}"
            )
        if self._m > 1:
            u = self._check_inputs(x, u, "u")
        elif u.shape != x.shape[:2]:
            raise DataError(
                f"u must have shape {tuple(x.shape[:2])} to match x, got {tuple(u.shape)}"
            )
        x, u = self._cast(x), self._cast(u)
        # v: (batch, m), (batch, m, inputs) for several
        if hold == "zoh":
            v, ramp = self.input_to_v(x[:, :-1], u[:, :-1]), None
        else:
            v, v_end = self._ramp_ends(x, u)
            ramp = v_end - v
        z0 = self.phi(x[:, 0])
        z_next = self.linear.response(z0, v, block, ramp=ramp)  # (batch, m, n)
        x_hat = self._map_back(z_next, x)
        return Rollout(x_hat=x_hat, z=torch.cat([z0[:, None], z_next], dim=1), v=v)

    def predict(
        self, x: Tensor, u: Tensor, block: int | None = None, hold: str | None = None
    ) -> Tensor:
        """Predicted states ``(batch, m, n)`` at steps 1..m; see :meth:`rollout`."""
        return self.rollout(x, u, block, hold).x_hat

    # -- set-up and export -------------------------------------------------------------------

    def from_data_statistics(self, x: Tensor, u: Tensor) -> FLNet:
        """Fix the normalisers from training states ``(..., n)`` and inputs ``(...)``
        (``(..., m)`` for m inputs, one normaliser per input).

        Returns ``self``, so ``FLNet(n, dt).from_data_statistics(x, u)`` reads as one step.
        """
        x_lo, x_hi, u_lo, u_hi = self._domain_of(x, u)
        self.x_norm.fit(x)
        self.u_norm.fit(u.reshape(-1, self._m))
        with torch.no_grad():
            self.x_min.copy_(x_lo)
            self.x_max.copy_(x_hi)
            self.u_min.copy_(u_lo)
            self.u_max.copy_(u_hi)
        if self.prior_maps is not None:
            self._fit_prior(x.detach().reshape(-1, self._n), u.detach().reshape(-1))
        return self

    @torch.no_grad()
    def _fit_prior(self, x: Tensor, u: Tensor, rows: int = 20000) -> None:
        """The prior's scales from training states ``(N, n)`` and inputs ``(N,)``, and the
        (A, B) start: the prior's chain in the scaled coordinates.

        ``z = D^{-1} (phi_prior - mu)`` and ``v = v_prior / v_scale`` turn the chain
        ``(N_c, e_n)`` into ``(D^{-1} N_c D, D^{-1} e_n v_scale)``, exactly (same ZOH).
        ``v_scale = max |v_prior| / max |u~|`` keeps ``|v|`` within the training inputs'
        normalised range, where the L3 barrier is flat.
        """
        step = max(1, x.shape[0] // rows)
        xs, us = x[::step].double(), u[::step].double()
        zp = prior_phi(self.prior_maps, xs)
        alpha_p, beta_p = prior_gains(self.prior_maps, xs)
        v_prior = (us - alpha_p) / beta_p
        if not (torch.isfinite(zp).all() and torch.isfinite(v_prior).all()):
            raise DataError("the prior's phi or v is not finite on the training states")
        self.z_norm.fit(zp)
        self.z_norm.mean[1:] = 0.0
        u_tilde = self.u_norm(us[:, None])[:, 0]
        scale = v_prior.abs().max() / u_tilde.abs().max().clamp(min=1e-12)
        self.v_scale.copy_(scale.clamp(min=1e-12))
        d = self.z_norm.std.double()
        shift, e_n = self.linear._shift.double(), self.linear._e_n.double()
        a_c = shift * d[None, :] / d[:, None]
        b_c = e_n * self.v_scale.double() / d
        rate = self.linear.rate_scale
        self.prior_delta_a.copy_((a_c - shift) / rate)
        self.prior_delta_b.copy_((b_c - e_n) / rate)
        self.linear.delta_a.copy_(self.prior_delta_a)
        self.linear.delta_b.copy_(self.prior_delta_b)
        self.linear.ratio_reference.fill_(1.0)
        self.linear.ratio_reference.copy_(self.linear.controllability_ratio())

    def widen_domain(self, x: Tensor, u: Tensor) -> FLNet:
        """Grow the training domain to also cover states ``(..., n)`` and inputs ``(...)``
        (``(..., m)``), keeping the normalisers (fine-tuning on added data). Returns ``self``."""
        x_lo, x_hi, u_lo, u_hi = self._domain_of(x, u)
        with torch.no_grad():
            self.x_min.copy_(torch.minimum(self.x_min, x_lo))
            self.x_max.copy_(torch.maximum(self.x_max, x_hi))
            self.u_min.copy_(torch.minimum(self.u_min, u_lo))
            self.u_max.copy_(torch.maximum(self.u_max, u_hi))
        return self

    def _domain_of(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The box ``(n,)`` of states ``x`` ``(..., n)`` and the range of inputs ``u``
        ``(..., m)`` (one input: any shape, a range of shape ``()``), as the domain stores
        them (detached, in its dtype)."""
        if x.shape[-1:] != (self._n,):
            raise DataError(f"x must have shape (..., {self._n}), got {tuple(x.shape)}")
        if self._m > 1 and u.shape[-1:] != (self._m,):
            raise DataError(f"u must have shape (..., {self._m}), got {tuple(u.shape)}")
        flat_x = x.detach().reshape(-1, self._n).to(self.x_min)
        flat_u = u.detach().reshape(-1, self._m).to(self.u_min)
        shape = self.u_min.shape
        u_lo, u_hi = (b.reshape(shape) for b in (flat_u.amin(dim=0), flat_u.amax(dim=0)))
        return flat_x.amin(dim=0), flat_x.amax(dim=0), u_lo, u_hi

    def training_domain(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(x_min (n,), x_max (n,), u_min (), u_max ())`` (``u_min``, ``u_max`` ``(m,)`` for
        m inputs): the box of the training states
        and the range of the training inputs (``+-inf`` where unknown: a model whose
        normalisers were never fitted, or a checkpoint saved before the domain was stored)."""
        return self.x_min, self.x_max, self.u_min, self.u_max

    def state_space(self) -> control.StateSpace:
        """The learned ``(A, B)`` as ``control.StateSpace(A, B, I, 0, dt)`` (float64)."""
        return self.linear.to_state_space()

    def extra_repr(self) -> str:
        if self._m > 1:
            return f"n={self._n}, dt={self._dt}, m={self._m}, indices={self._indices}"
        return f"n={self._n}, dt={self._dt}"
