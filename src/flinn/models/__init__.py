"""Learnable pieces of a feedback linearisation and the composed model :class:`FLNet`."""

from .coupling import CoordinateCoupling, InvertibleMap
from .flnet import FLNet, ModelConfig, Rollout, default_indices
from .input_gain import InvertibleGain
from .linear import DiscreteLinearModel, InvertibleLinear, brunovsky_zoh
from .mlp import MLP
from .normalization import Normalizer

__all__ = [
    "MLP",
    "CoordinateCoupling",
    "DiscreteLinearModel",
    "FLNet",
    "InvertibleGain",
    "InvertibleLinear",
    "InvertibleMap",
    "ModelConfig",
    "Normalizer",
    "Rollout",
    "brunovsky_zoh",
    "default_indices",
]
