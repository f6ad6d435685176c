"""Peers: established identification methods fit on flinn's data and judged like its model.

``dmdc`` (linear with an offset), ``edmdc`` / ``edmdc-lifted`` (Koopman on polynomial or RBF
dictionaries, with or without re-lifting), ``sindyc`` / ``sindyc-discrete`` (sparse regression
with pysindy, the optional extra ``flinn[peers]``) and ``sindyc-fl`` (the analytic feedback
linearization of the identified SINDYc model). Each is fit on the training trajectories with
its hyper-parameters chosen on a validation split of them, never on the test set.
"""

from .base import MissingExtra, Peer, PeerPrediction, Selection, UnsupportedData
from .dmdc import DMDc
from .edmdc import EDMDc, LiftedEDMDc
from .linearization import SINDYcLinearization
from .registry import PEERS, make_peer, peer_names
from .results import PeerEvaluation, evaluate_peer, evaluate_peers
from .sindyc import DiscreteSINDYc, SINDYc

__all__ = [
    "DMDc",
    "DiscreteSINDYc",
    "EDMDc",
    "LiftedEDMDc",
    "MissingExtra",
    "PEERS",
    "Peer",
    "PeerEvaluation",
    "PeerPrediction",
    "SINDYc",
    "SINDYcLinearization",
    "Selection",
    "UnsupportedData",
    "evaluate_peer",
    "evaluate_peers",
    "make_peer",
    "peer_names",
]
