"""torchrl_veronica: smooth, robust neural control policies from trajectory optimization.

Implements VERONICA (adversarially regularized policy learning guided by trajectory optimization)
on TorchRL: batched box-DDP teachers, ADMM coupling, smoothness-regularized behaviour cloning
losses, and disturbed PyBullet evaluation.

``load_policy`` (:func:`torchrl_veronica.run.load_policy`) is read on first use, so that
``import torchrl_veronica`` (and the ``veronica`` command's start) stays light.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["__version__", "load_policy"]


def __getattr__(name: str) -> Any:
    if name == "load_policy":
        from .run.policy_loading import load_policy

        return load_policy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
