"""torchrl_veronica: smooth, robust neural control policies from trajectory optimization.

Implements VERONICA (adversarially regularized policy learning guided by trajectory optimization)
on TorchRL: batched box-DDP teachers, ADMM coupling, smoothness-regularized behaviour cloning
losses, and disturbed PyBullet evaluation.
"""

from .policy_loading import load_policy

__version__ = "0.1.0"

__all__ = ["__version__", "load_policy"]
