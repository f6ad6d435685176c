"""The learned model as flinn hands it out: an FLNet that can build its own controller.

The network (:class:`flinn.models.FLNet`) knows nothing of controllers: the models layer never
imports this one. The control layer wraps it, as python-control's ``feedback()`` wraps two
systems, and this subclass adds the methods that need both: :meth:`controller` and
:meth:`mpc`. It holds no
state of its own (same parameters, buffers and checkpoints; a model loaded from a run folder
that holds a control checkpoint refers to that model too), and every model flinn builds or
loads (``flinn.fit``, ``flinn.load``, training, ``load_run``) is one, so
``model.controller(...)`` works whatever was imported first.
"""

from __future__ import annotations

from typing import Any

from ..models import FLNet
from .controller import LinearizingController
from .mpc import MPCController

__all__ = ["ControllableFLNet"]


class ControllableFLNet(FLNet):
    """An :class:`~flinn.models.FLNet` with :meth:`controller`; ``flinn.FLNet`` is this class.

    Example:
        >>> model = ControllableFLNet(2, 0.01)
        >>> ctrl = model.controller(poles_per_second=[-3.0, -4.0])
        >>> sorted(ctrl.poles.round(4).tolist())  # exp(s dt): the integrator's, then the two
        [0.8869, 0.9608, 0.9704]
    """

    @property
    def control_model(self) -> ControllableFLNet:
        """The model :meth:`controller` and :meth:`mpc` run on: the run's control checkpoint
        where this model was loaded from a run folder that has one (``flinn train`` trains
        it after the predictor, see :mod:`flinn.evaluation.control_model`), else ``self``."""
        return self.__dict__.get("_control_model") or self

    def use_control_model(self, model: ControllableFLNet | None) -> None:
        """Make ``model`` (same ``n``, ``m`` and ``dt``) the one the controllers run on
        (None: this model itself). It is not a submodule: not in ``state_dict``, not moved
        by ``to()``."""
        if model is not None and (model.n, model.m, model.dt) != (self.n, self.m, self.dt):
            raise ValueError(
                f"a control model must have n, m and dt of this one ({self.n}, {self.m}, "
                f"{self.dt:g}), got ({model.n}, {model.m}, {model.dt:g})"
            )
        self.__dict__["_control_model"] = model  # a plain attribute: no submodule

    def controller(self, K: Any = None, **options: Any) -> LinearizingController:  # noqa: N803
        """The paper's ``u = alpha(x) + beta(x) K (phi(x) - phi(x_eq))`` through this model,
        made offset-free (:class:`~flinn.feedback.LinearizingController`).

        Give a gain ``K`` ``(m, n)`` (acting as ``v = K (z - z_eq)``), ``n`` discrete
        ``poles`` for ``eig(A + B K)``, the same as continuous ``poles_per_second`` (1/s), or
        ``lqr=(Q, R)``; none gives ``v = 0``, ``u = alpha(x)``. ``x_eq`` defaults to the origin.
        A sampled-data controller at :attr:`dt` (zero-order hold); ``u = ctrl(x)`` is
        ``(batch,)`` for one input and ``(batch, m)`` for ``m >= 2``. ``options``: those of
        :class:`~flinn.feedback.LinearizingController`. It runs on :attr:`control_model`.
        """
        return LinearizingController(self, K, **options)

    def mpc(
        self,
        horizon_s: float,
        Q: Any,  # noqa: N803
        R: Any,  # noqa: N803
        u_limits: Any = None,
        **options: Any,
    ) -> MPCController:
        """Constrained MPC through this model (:class:`~flinn.feedback.mpc.MPCController`:
        ``x_limits``, ``x_eq``, ``period``, ...), with the contract of :meth:`controller`;
        needs the extra ``flinn[mpc]``."""
        return MPCController(self, horizon_s, Q, R, u_limits, **options)
