"""Learnable pieces of a feedback linearisation and the composed model :class:`FLNet`."""

from .coupling import CoordinateCoupling, InvertibleMap
from .flnet import FLNet, ModelConfig, Rollout
from .linear import DiscreteLinearModel, InvertibleLinear, brunovsky_zoh
from .mlp import MLP
from .normalization import Normalizer

__all__ = [
    "MLP",
    "CoordinateCoupling",
    "DiscreteLinearModel",
    "FLNet",
    "InvertibleLinear",
    "InvertibleMap",
    "ModelConfig",
    "Normalizer",
    "Rollout",
    "brunovsky_zoh",
]
