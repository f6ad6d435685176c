"""Controllers through a feedback linearisation (the paper's section V, made offset-free), one
path for ``m >= 1`` inputs.

The control layer wraps a model (as python-control's ``feedback()`` wraps two systems); the
model never imports it. :class:`ControllableFLNet` is the learned model with
:meth:`~ControllableFLNet.controller`, and every model flinn builds or loads is one.
``MultiLinearizingController``, ``MultiServoController`` and ``MultiAnalyticController`` are
the older ``m >= 2`` names of the same classes.
"""

from .analytic_controller import AnalyticController, BlockLinearization, MultiAnalyticController
from .controller import LinearizingController, MultiLinearizingController
from .design import (
    augment_integral,
    controllability_rank,
    lqr_gain,
    place_gain,
    poles_from_continuous,
)
from .learned_maps import default_outputs
from .model import ControllableFLNet
from .mpc import MPCController, MPCFlags
from .servo import MultiServoController, ServoController, chain_outputs
from .trust_region import DomainFlags, TrustRegion, input_bounds

__all__ = [
    "AnalyticController",
    "BlockLinearization",
    "ControllableFLNet",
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
    "controllability_rank",
    "default_outputs",
    "input_bounds",
    "lqr_gain",
    "place_gain",
    "poles_from_continuous",
]
