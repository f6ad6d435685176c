"""SINDYc's model of a run's training data as a ``--prior`` file: a nominal model from the
data alone (no true f), issue 24's "start from the linearizing coordinates of a SINDYc model
fitted to the same data".

    PYTHONPATH=src python benchmarks/sindyc_prior.py DATA.npz OUT.py
    flinn train --system c1 --seed 0 --prior OUT.py:MODEL ...

fits the controller peer's SINDYc (:func:`flinn.evaluation.peers.sindyc_control.
fit_control_model`: its library, its input pruning) on all of ``DATA.npz`` and writes
``OUT.py`` (:func:`flinn.evaluation.peers.sindyc_prior.prior_file_text`). ``flinn train
--prior sindyc`` does the same inside a run, on its training split only.
"""

from __future__ import annotations

import sys
from pathlib import Path

from flinn.data import Dataset
from flinn.evaluation.peers.sindyc_control import fit_control_model
from flinn.evaluation.peers.sindyc_prior import prior_file_text


def main(data: str, out: str) -> None:
    fit = fit_control_model(Dataset.load(data))
    Path(out).write_text(prior_file_text(fit, data), encoding="utf-8")
    print(f"wrote {out}: {fit.describe()['hyperparameters']}, {fit.seconds:.1f} s")
    for line in fit.equations:
        print(" ", line)


if __name__ == "__main__":
    main(*sys.argv[1:3])
