"""Controllers through a learned feedback linearisation (the paper's section V).

The control layer wraps a model (as python-control's ``feedback()`` wraps two systems); the
model never imports it. Importing this package registers :class:`LinearizingController` as
the factory behind :meth:`flinn.models.FLNet.controller`.
"""

from ..models.flnet import set_controller_factory
from .controller import LinearizingController
from .design import place_gain, poles_from_continuous

__all__ = ["LinearizingController", "place_gain", "poles_from_continuous"]

set_controller_factory(LinearizingController)
