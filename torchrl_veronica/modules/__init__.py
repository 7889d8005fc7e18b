"""Policy networks (paper App. C) returned as TorchRL ``TensorDictModule``s by ``make_policy``."""

from .mlp import MLP
from .normalization import Destandardize, Standardize, standardization_stats
from .policy import POLICY_KINDS, make_policy
from .residual_mlp import ResidualMLP
from .squash import TanhSquash

__all__ = [
    "MLP",
    "POLICY_KINDS",
    "Destandardize",
    "ResidualMLP",
    "Standardize",
    "TanhSquash",
    "make_policy",
    "standardization_stats",
]
