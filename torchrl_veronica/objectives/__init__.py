"""Smoothness-regularized behaviour-cloning losses as TorchRL ``LossModule``s (paper Sec. 3).

Every module emits scalar ``loss_*`` entries (plus detached diagnostics), so they add to any
TorchRL loss by summing the ``loss_*`` keys. The maths lives in :mod:`.functional`.
"""

from ._smoothness_base import check_scale
from .adversarial import AdversarialSmoothness
from .behavior_cloning import BehaviorCloningLoss
from .gaussian import GaussianSmoothness
from .jacobian import JacobianSmoothness
from .stackelberg import StackelbergSmoothness
from .veronica import VeronicaLoss

__all__ = [
    "AdversarialSmoothness",
    "BehaviorCloningLoss",
    "GaussianSmoothness",
    "JacobianSmoothness",
    "StackelbergSmoothness",
    "VeronicaLoss",
    "check_scale",
]
