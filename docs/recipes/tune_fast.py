"""The search behind the tuned recipes in ``flinn.training.recipes`` (issue 9).

Every trial trains from the same base configuration for the same wall-clock minutes (one
torch thread), so the search rewards what trains well in minutes. The objective is
``flinn tune``'s: the best validation error on the split held out of the training data (no
test trajectory is seen). The recipe then fixes the epochs that the best trial ran, so that
``flinn train --system NAME`` repeats that trial exactly, on any machine.

Run: ``python docs/recipes/tune_fast.py c1 3.5 12 runs/tune-c1`` (system, minutes per trial,
trials, output folder); the folder's provenance.json is what docs/recipes/<system>/ keeps.
"""

import sys

import torch

from flinn.training import TrainConfig
from flinn.training.tuning import Categorical, Float, Int, Widths, tune

#: What the search varies; everything else is TrainConfig's default.
SPACE = {
    "learning_rate": Float(3e-4, 1e-2, log=True),
    "batch_size": Categorical((64, 128, 256)),
    "window": Categorical((50, 100, 200)),
    "curriculum_epochs": Int(1, 6),
    "plateau_patience": Int(3, 15),
    "model.coupling_hidden": Widths(((32, 32), (64, 64))),
    "model.alpha_hidden": Widths(((32, 32), (64, 64))),
    "model.beta_hidden": Widths(((32, 32), (64, 64))),
}

if __name__ == "__main__":
    torch.set_num_threads(1)
    system, minutes, trials, out = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    base = TrainConfig(epochs=1000, max_minutes=minutes)
    print(tune(trials, out, system=system, config=base, study=f"{system}-fast", space=SPACE))
