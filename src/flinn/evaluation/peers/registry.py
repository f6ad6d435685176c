"""Peers by name: the strings ``flinn evaluate --baselines`` accepts."""

from __future__ import annotations

from typing import Any

from ...errors import ArgumentError
from .base import Peer
from .dmdc import DMDc
from .edmdc import EDMDc, LiftedEDMDc
from .linearization import SINDYcLinearization
from .sindyc import DiscreteSINDYc, SINDYc

__all__ = ["PEERS", "make_peer", "peer_names"]

#: name -> class. ``edmdc`` re-lifts at every step, ``edmdc-lifted`` does not;
#: ``sindyc-fl`` is the analytic feedback linearization of the identified SINDYc model.
PEERS: dict[str, type[Peer]] = {
    cls.name: cls for cls in (DMDc, EDMDc, LiftedEDMDc, SINDYc, DiscreteSINDYc, SINDYcLinearization)
}


def peer_names() -> list[str]:
    """Every peer's name, in the registry's order."""
    return list(PEERS)


def make_peer(name: str, **options: Any) -> Peer:
    """A new, unfitted peer by name; ``options`` go to its constructor (e.g. ``grid``)."""
    if not isinstance(name, str) or name not in PEERS:
        raise ArgumentError(f"unknown peer {name!r}; choose from {', '.join(PEERS)}")
    return PEERS[name](**options)
