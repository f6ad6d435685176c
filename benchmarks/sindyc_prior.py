"""SINDYc's model of a run's training data as a ``--prior`` file: a nominal model from the
data alone (no true f), issue 24's "start from the linearizing coordinates of a SINDYc model
fitted to the same data".

    PYTHONPATH=src python benchmarks/sindyc_prior.py DATA.npz OUT.py
    flinn train --system c1 --seed 0 --prior OUT.py:MODEL ...

fits the controller peer's SINDYc (:func:`flinn.evaluation.peers.sindyc_control.
fit_control_model`: its library, its input pruning) on ``DATA.npz`` and writes ``OUT.py``,
whose ``MODEL()`` is that :class:`~flinn.evaluation.peers.sindyc_control.IdentifiedSystem`
with every coefficient written out (so the prior's SHA-256 covers them).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from flinn.data import Dataset
from flinn.evaluation.peers.sindyc_control import fit_control_model


def _array(values: np.ndarray | None) -> str:
    return "None" if values is None else f"np.array({np.asarray(values).tolist()!r})"


def main(data: str, out: str) -> None:
    fit = fit_control_model(Dataset.load(data))
    system, features = fit.system, fit.system.features
    low, high = system.initial_box
    equations = "\n".join(f"#   {line}" for line in fit.equations)
    Path(out).write_text(
        f'''"""SINDYc's model of {data} (benchmarks/sindyc_prior.py), as a --prior file."""

import numpy as np

from flinn.evaluation.peers.sindyc import AffineFeatures
from flinn.evaluation.peers.sindyc_control import IdentifiedSystem

# The fitted right-hand sides:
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
''',
        encoding="utf-8",
    )
    print(f"wrote {out}: {fit.describe()['hyperparameters']}, {fit.seconds:.1f} s")
    for line in fit.equations:
        print(" ", line)


if __name__ == "__main__":
    main(*sys.argv[1:3])
