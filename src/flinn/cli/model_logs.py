"""Logs given to a trained model: their state columns matched to the model's."""

from __future__ import annotations

import sys

__all__ = ["logs_for_model"]


def logs_for_model(dataset, info: dict):  # noqa: ANN001, ANN201
    """``dataset`` with its state columns matched to the model's by name.

    Columns in another order are put in the model's; names that are not the model's are
    used by position, with a warning on stderr (they were used that way before names were
    checked; a later version may refuse them).
    """
    names = info.get("state_names")
    if not names or tuple(names) == dataset.state_names or len(names) != dataset.n:
        return dataset
    if sorted(names) == sorted(dataset.state_names):
        print(
            f"flinn: the data's state columns {', '.join(dataset.state_names)} are put in the "
            f"model's order: {', '.join(names)}",
            file=sys.stderr,
        )
        return dataset.with_state_order(names)
    print(
        f"flinn: warning: the data's states ({', '.join(dataset.state_names)}) are not the "
        f"model's ({', '.join(names)}); using them by position",
        file=sys.stderr,
    )
    return dataset
