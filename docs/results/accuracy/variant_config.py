"""Write a system's recipe with some fields changed, as a config for ``flinn train --config``.

    python docs/results/accuracy/variant_config.py SYSTEM OUT.toml [FIELD=VALUE ...]

FIELD is a TrainConfig field, ``loss.NAME`` or ``model.NAME``; VALUE a Python literal, e.g.
``early_windows=0.5``, ``loss.a5=1.0``, ``model.blocks=2``, ``'strategy="two-stage"'``,
``'state_weights=(10.0, 1.0, 1.0)'``, ``seed=1``.
"""

from __future__ import annotations

import ast
import dataclasses
import sys

from flinn.training.config import save_config
from flinn.training.recipes import default_config


def main(system: str, out: str, *pairs: str) -> None:
    config = default_config(system)
    for pair in pairs:
        key, text = pair.split("=", 1)
        value = ast.literal_eval(text)
        if key.startswith("loss."):
            config = config.replace(loss=dataclasses.replace(config.loss, **{key[5:]: value}))
        elif key.startswith("model."):
            config = config.replace(model=dataclasses.replace(config.model, **{key[6:]: value}))
        else:
            config = config.replace(**{key: value})
    save_config(config, out)


if __name__ == "__main__":
    main(*sys.argv[1:])
