"""``flinn train --prior sindyc``: a nominal model from the data alone, SINDYc's.

The controller peer's SINDYc (:func:`~flinn.evaluation.peers.sindyc_control.
fit_control_model`: its library, its input pruning) is fitted on the run's training split and
written out as a ``--prior`` file, ``prior.py`` in the run folder, whose ``MODEL()`` is that
:class:`~flinn.evaluation.peers.sindyc_control.IdentifiedSystem` with every coefficient
written out (Python's float ``repr`` reads back to the same bits, and the prior's SHA-256
covers them). The learned maps then correct SINDYc's feedback linearization, as they
correct a nominal model's with ``--prior nominal`` (docs/prior.md, "A data-only prior").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...data import Dataset
from .sindyc_control import ControlFit, IdentifiedSystem, fit_control_model

__all__ = ["prior_file_text", "sindyc_prior"]


def sindyc_prior(
    train: Dataset, outputs: Sequence[int] | None = None
) -> tuple[IdentifiedSystem, str]:
    """SINDYc's model of ``train`` (the training split, never the validation one) and the
    text of a ``--prior`` file that rebuilds it (:func:`prior_file_text`).

    ``outputs``: the output state (one input); default the first state.

    Raises:
        MissingExtra: pysindy is not installed (``pip install flinn[peers]``).
    """
    fit = fit_control_model(train, outputs=outputs)
    return fit.system, prior_file_text(fit, f"{train.num_trajectories} training trajectories")


def prior_file_text(fit: ControlFit, data: str) -> str:
    """The Python source of a ``--prior`` file whose ``MODEL()`` is ``fit.system``.

    ``data``: what the model was fitted on, for the file's docstring."""
    system, features = fit.system, fit.system.features
    low, high = system.initial_box
    equations = "\n".join(f"#   {line}" for line in fit.equations)
    return f'''"""SINDYc's model of {data}, as a --prior file (flinn's sindyc_prior)."""

import numpy as np

from flinn.evaluation.peers.sindyc import AffineFeatures
from flinn.evaluation.peers.sindyc_control import IdentifiedSystem

# The fitted right-hand sides ({fit.hyperparameters}):
{equations}
FEATURES = AffineFeatures(
    powers_f={_array(features.powers_f)},
    powers_g={_array(features.powers_g)},
    fourier={int(features.fourier)},
    powers_p={_array(features.powers_p)},
)
COEFFICIENTS = {_array(system.coefficients)}


def MODEL() -> IdentifiedSystem:  # noqa: N802
    return IdentifiedSystem(
        FEATURES, COEFFICIENTS, {system.m}, ({list(low)!r}, {list(high)!r}),
        {tuple(system.output_states)!r}, {tuple(system.state_names)!r},
    )
'''


def _array(values: np.ndarray | None) -> str:
    return "None" if values is None else f"np.array({np.asarray(values).tolist()!r})"
