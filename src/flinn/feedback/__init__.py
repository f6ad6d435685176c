"""Controllers through a feedback linearisation (the paper's section V, made offset-free).

The control layer wraps a model (as python-control's ``feedback()`` wraps two systems); the
model never imports it. Importing this package registers :class:`LinearizingController` as
the factory behind :meth:`flinn.models.FLNet.controller`.
"""

from ..models.flnet import set_controller_factory
from .analytic_controller import AnalyticController, chain_zoh
from .controller import LinearizingController
from .design import (
    augment_integral,
    controllability_rank,
    lqr_gain,
    place_gain,
    poles_from_continuous,
)
from .servo import ServoController
from .trust_region import DomainFlags, TrustRegion, input_bounds

__all__ = [
    "AnalyticController",
    "DomainFlags",
    "LinearizingController",
    "ServoController",
    "TrustRegion",
    "augment_integral",
    "chain_zoh",
    "controllability_rank",
    "input_bounds",
    "lqr_gain",
    "place_gain",
    "poles_from_continuous",
]

set_controller_factory(LinearizingController)
