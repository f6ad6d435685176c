"""Controllers through a feedback linearisation (the paper's section V, made offset-free).

The control layer wraps a model (as python-control's ``feedback()`` wraps two systems); the
model never imports it. Importing this package registers :func:`controller_for` as the
factory behind :meth:`flinn.models.FLNet.controller`: a :class:`LinearizingController` for a
single-input model, a :class:`MultiLinearizingController` for ``m >= 2`` inputs; and
:class:`MPCController` as the one behind :meth:`flinn.models.FLNet.mpc`.
"""

from typing import Any

from ..models.flnet import set_controller_factory, set_mpc_factory
from .analytic_controller import AnalyticController, chain_zoh
from .analytic_multi_controller import BlockLinearization, MultiAnalyticController
from .controller import LinearizingController
from .controller_multi import MultiLinearizingController
from .design import (
    augment_integral,
    controllability_rank,
    lqr_gain,
    place_gain,
    poles_from_continuous,
)
from .mpc import MPCController, MPCFlags
from .servo import ServoController
from .servo_multi import MultiServoController, chain_outputs
from .trust_region import DomainFlags, TrustRegion, input_bounds, input_bounds_multi

__all__ = [
    "AnalyticController",
    "BlockLinearization",
    "DomainFlags",
    "LinearizingController",
    "MPCController",
    "MPCFlags",
    "MultiAnalyticController",
    "MultiLinearizingController",
    "MultiServoController",
    "ServoController",
    "TrustRegion",
    "augment_integral",
    "chain_outputs",
    "chain_zoh",
    "controllability_rank",
    "controller_for",
    "input_bounds",
    "input_bounds_multi",
    "lqr_gain",
    "place_gain",
    "poles_from_continuous",
]


def controller_for(model: Any, K: Any = None, **options: Any) -> Any:  # noqa: N803
    """The linearizing controller of a learned model: :class:`LinearizingController` for one
    input, :class:`MultiLinearizingController` for ``model.m >= 2`` (``u`` then
    ``(batch, m)``)."""
    if int(getattr(model, "m", 1)) > 1:
        return MultiLinearizingController(model, K, **options)
    return LinearizingController(model, K, **options)


set_controller_factory(controller_for)
set_mpc_factory(MPCController)
