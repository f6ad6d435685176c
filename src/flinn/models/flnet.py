"""The whole learnable feedback linearisation: alpha, beta, phi and the linear pair (A, B)."""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn

from ..errors import ArgumentError, ConfigError, DataError, FlinnError
from .coupling import InvertibleMap
from .linear import DiscreteLinearModel
from .mlp import MLP
from .normalization import Normalizer

if TYPE_CHECKING:  # python-control imports matplotlib: load it only when used
    import control

__all__ = ["FLNet", "ModelConfig", "Rollout", "set_controller_factory"]

# Builds FLNet.controller's result. The control layer (flinn.feedback) registers it on import,
# so that this module never imports the layer above it.
_controller_factory: Callable[..., Any] | None = None


def set_controller_factory(factory: Callable[..., Any]) -> None:
    """Register ``factory(model, K, **options)`` as what :meth:`FLNet.controller` returns."""
    global _controller_factory
    _controller_factory = factory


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
        if not isinstance(self.dtype, str) or self.dtype not in _DTYPES:
            raise ConfigError(
                f"ModelConfig.dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}"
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
        v: new inputs at steps 0..m-1, ``(batch, m)``.
    """

    x_hat: Tensor
    z: Tensor
    v: Tensor


def _signed_floor(a: Tensor, eps: float) -> Tensor:
    """The paper's ``p(a) = sgn(a) max(|a|, eps)`` with ``sgn(0) = +1``, so ``|p| >= eps``."""
    floor = torch.full_like(a, eps)
    return torch.where(a.abs() >= eps, a, torch.where(a >= 0, floor, -floor))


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
        self, n: int, dt: float, config: ModelConfig | Mapping[str, Any] | None = None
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
        self.x_norm = Normalizer(n)
        self.u_norm = Normalizer(1)
        self.alpha_net = MLP(n, 1, config.alpha_hidden)
        self.beta_net = MLP(n, 1, config.beta_hidden)
        with torch.no_grad():
            # Start beta near +std_u: v then starts near the normalised input instead of
            # ~10x it (default-initialised outputs are ~0.1), and far from the eps1 floor.
            self.beta_net.net[-1].bias.fill_(1.0)
        self.inn = InvertibleMap(n, config.blocks, config.coupling_hidden, config.s_bound)
        rate_scale = config.rate_scale if config.rate_scale is not None else 1.0 / dt
        self.linear = DiscreteLinearModel(n, dt, rate_scale)
        # The training domain (a controller's trust region): the box of the training states
        # and the range of the training inputs, set by from_data_statistics. +-inf until then,
        # and for checkpoints saved before these buffers existed (see _default_domain).
        self.register_buffer("x_min", torch.full((n,), -torch.inf))
        self.register_buffer("x_max", torch.full((n,), torch.inf))
        self.register_buffer("u_min", torch.tensor(-torch.inf))
        self.register_buffer("u_max", torch.tensor(torch.inf))
        self.register_load_state_dict_pre_hook(_default_domain)
        self.to(config.torch_dtype)

    @property
    def n(self) -> int:
        """State dimension."""
        return self._n

    @property
    def dt(self) -> float:
        """Sampling period, seconds."""
        return self._dt

    @property
    def config(self) -> ModelConfig:
        """The architecture this model was built with."""
        return self._config

    @property
    def A(self) -> Tensor:  # noqa: N802
        """Learned discrete ``A``, ``(n, n)``."""
        return self.linear.A

    @property
    def B(self) -> Tensor:  # noqa: N802
        """Learned discrete ``B``, ``(n, 1)``."""
        return self.linear.B

    def _cast(self, t: Tensor) -> Tensor:
        ref = self.linear.delta_a
        return t.to(dtype=ref.dtype, device=ref.device)

    def _check_state(self, x: Tensor, name: str = "x") -> Tensor:
        if x.shape[-1:] != (self._n,):
            raise DataError(f"{name} must have shape (..., {self._n}), got {tuple(x.shape)}")
        return self._cast(x)

    # -- the input transformation ------------------------------------------------------------

    def _gains(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised ``(a, p(b))`` of shapes ``(...)`` for states ``(..., n)``."""
        x_tilde = self.x_norm(x)
        a = self.alpha_net(x_tilde)[..., 0]
        b = _signed_floor(self.beta_net(x_tilde)[..., 0], self._config.eps1)
        if self._config.input_form == "gamma-beta":
            # The network gives gamma: v = u / beta + gamma = (u~ - a) / p(b) with
            # a = -mean_u / std_u - gamma p(b), so u = 0 gives v = gamma whatever beta is.
            u0 = -self.u_norm.mean[0] / self.u_norm.std[0]
            a = u0 - a * b
        return a, b

    def alpha(self, x: Tensor) -> Tensor:
        """``alpha(x)`` in input units, ``(..., n) -> (...)``."""
        x = self._check_state(x)
        return self.u_norm.inverse(self._gains(x)[0][..., None])[..., 0]

    def beta(self, x: Tensor) -> Tensor:
        """``beta(x)`` in input units per unit v, ``(..., n) -> (...)``.

        ``|beta| >= eps1 * std_u`` everywhere (``eps1`` itself before normalisation is set).
        """
        x = self._check_state(x)
        return self._gains(x)[1] * self.u_norm.std[0]

    def input_to_v(self, x: Tensor, u: Tensor) -> Tensor:
        """``v = (u - alpha(x)) / beta(x)`` for ``x`` ``(..., n)`` and ``u`` ``(...)``."""
        x = self._check_state(x)
        a, b = self._gains(x)
        return (self.u_norm(self._cast(u)[..., None])[..., 0] - a) / b

    def v_to_input(self, x: Tensor, v: Tensor) -> Tensor:
        """``u = alpha(x) + beta(x) v`` for ``x`` ``(..., n)`` and ``v`` ``(...)``."""
        x = self._check_state(x)
        a, b = self._gains(x)
        return self.u_norm.inverse((a + b * self._cast(v))[..., None])[..., 0]

    # -- the change of coordinates -----------------------------------------------------------

    def phi(self, x: Tensor) -> Tensor:
        """``z = phi(x)``, ``(..., n) -> (..., n)``."""
        return self.inn(self.x_norm(self._check_state(x)))

    def phi_inverse(self, z: Tensor) -> Tensor:
        """``x = phi^{-1}(z)``, ``(..., n) -> (..., n)``."""
        return self.x_norm.inverse(self.inn.inverse(self._check_state(z, "z")))

    # -- prediction (Algorithm 1) ------------------------------------------------------------

    def rollout(self, x: Tensor, u: Tensor, block: int | None = None) -> Rollout:
        """Algorithm 1 over whole windows, without a loop over time.

        ``z[0] = phi(x[:, 0])``; ``v[k]`` from the *measured* ``x[:, k]``, ``u[:, k]``;
        ``z[k+1] = A z[k] + B v[k]``; ``x_hat[k] = phi^{-1}(z[k])`` for ``k = 1..m``.
        alpha/beta and ``phi^{-1}`` each run once on all ``batch * m`` points, and the
        linear recurrence is evaluated in closed form, in blocks of ``block`` steps for long
        horizons, so memory stays linear in m (:meth:`DiscreteLinearModel.response`).

        Args:
            x: measured states, ``(batch, m + 1, n)``.
            u: applied inputs, ``(batch, m + 1)``; the last one is not used.
            block: block length of the linear recurrence; ``None`` (default) picks it from m.
        """
        if x.ndim != 3 or x.shape[-1] != self._n or x.shape[1] < 2:
            raise DataError(
                f"x must have shape (batch, m + 1, {self._n}) with m >= 1, got {tuple(x.shape)}"
            )
        if u.shape != x.shape[:2]:
            raise DataError(
                f"u must have shape {tuple(x.shape[:2])} to match x, got {tuple(u.shape)}"
            )
        x, u = self._cast(x), self._cast(u)
        v = self.input_to_v(x[:, :-1], u[:, :-1])  # (batch, m)
        z0 = self.phi(x[:, 0])
        z_next = self.linear.response(z0, v, block)  # (batch, m, n)
        x_hat = self.phi_inverse(z_next)
        return Rollout(x_hat=x_hat, z=torch.cat([z0[:, None], z_next], dim=1), v=v)

    def predict(self, x: Tensor, u: Tensor, block: int | None = None) -> Tensor:
        """Predicted states ``(batch, m, n)`` at steps 1..m; see :meth:`rollout`."""
        return self.rollout(x, u, block).x_hat

    # -- set-up and export -------------------------------------------------------------------

    def from_data_statistics(self, x: Tensor, u: Tensor) -> FLNet:
        """Fix the normalisers from training states ``(..., n)`` and inputs ``(...)``.

        Returns ``self``, so ``FLNet(n, dt).from_data_statistics(x, u)`` reads as one step.
        """
        if x.shape[-1:] != (self._n,):
            raise DataError(f"x must have shape (..., {self._n}), got {tuple(x.shape)}")
        self.x_norm.fit(x)
        self.u_norm.fit(u.reshape(-1, 1))
        with torch.no_grad():
            flat_x = x.detach().reshape(-1, self._n).to(self.x_min)
            flat_u = u.detach().reshape(-1).to(self.u_min)
            self.x_min.copy_(flat_x.amin(dim=0))
            self.x_max.copy_(flat_x.amax(dim=0))
            self.u_min.copy_(flat_u.amin())
            self.u_max.copy_(flat_u.amax())
        return self

    def widen_domain(self, x: Tensor, u: Tensor) -> FLNet:
        """Grow the training domain to also cover states ``(..., n)`` and inputs ``(...)``,
        keeping the normalisers (fine-tuning on added data). Returns ``self``."""
        if x.shape[-1:] != (self._n,):
            raise DataError(f"x must have shape (..., {self._n}), got {tuple(x.shape)}")
        with torch.no_grad():
            flat_x = x.detach().reshape(-1, self._n).to(self.x_min)
            flat_u = u.detach().reshape(-1).to(self.u_min)
            self.x_min.copy_(torch.minimum(self.x_min, flat_x.amin(dim=0)))
            self.x_max.copy_(torch.maximum(self.x_max, flat_x.amax(dim=0)))
            self.u_min.copy_(torch.minimum(self.u_min, flat_u.amin()))
            self.u_max.copy_(torch.maximum(self.u_max, flat_u.amax()))
        return self

    def training_domain(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(x_min (n,), x_max (n,), u_min (), u_max ())``: the box of the training states
        and the range of the training inputs (``+-inf`` where unknown: a model whose
        normalisers were never fitted, or a checkpoint saved before the domain was stored)."""
        return self.x_min, self.x_max, self.u_min, self.u_max

    def state_space(self) -> control.StateSpace:
        """The learned ``(A, B)`` as ``control.StateSpace(A, B, I, 0, dt)`` (float64)."""
        return self.linear.to_state_space()

    def controller(self, K: Any = None, **options: Any) -> Any:  # noqa: N803
        """The paper's ``u = alpha(x) + beta(x) K (phi(x) - phi(x_eq))`` through this model.

        Give a gain ``K`` ``(1, n)`` (acting as ``v = K (z - z_eq)``) or ``n`` discrete
        ``poles`` for ``eig(A + B K)``; neither gives ``v = 0``, ``u = alpha(x)``. ``x_eq``
        defaults to the origin. A sampled-data controller at :attr:`dt` (zero-order hold);
        ``options`` and the result are those of :class:`flinn.feedback.LinearizingController`,
        which the control layer registers (this module never imports it).
        """
        if _controller_factory is None:
            raise FlinnError("no controller factory registered: import flinn.feedback first")
        return _controller_factory(self, K, **options)

    def extra_repr(self) -> str:
        return f"n={self._n}, dt={self._dt}"
