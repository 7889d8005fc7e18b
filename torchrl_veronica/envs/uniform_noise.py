"""Noise uniform in the ℓ∞ ball of radius ζ (paper Sec. 4, "Robustness"), seeded per transform."""

from __future__ import annotations

import torch

from .._utils import check_nonnegative
from .task_env_base import TaskEnvBase


class UniformBallNoise:
    """Draws ``δ`` with independent entries uniform in ``[-ζ, ζ]`` (so ``‖δ‖_∞ ≤ ζ``).

    Args:
        zeta: radius ``ζ ≥ 0``.
        seed: seed of a private CPU generator (``None``: torch's global RNG).
    """

    def __init__(self, zeta: float, seed: int | None = None) -> None:
        self.zeta = check_nonnegative("zeta", zeta)
        self.seed = seed
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(int(seed))

    def sample(self, like: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``δ`` shaped and typed like ``like``, zero where ``mask [like.shape[-1]]`` is False."""
        u = torch.rand(like.shape, generator=self.generator, dtype=torch.float64)
        delta = (2.0 * u - 1.0) * self.zeta
        delta = delta * mask.to(delta.device, torch.float64)
        return delta.to(dtype=like.dtype, device=like.device)


def task_env_of(transform) -> TaskEnvBase:
    """The :class:`TaskEnvBase` under ``transform`` (its parent's base env)."""
    try:
        parent = transform.parent
    except AttributeError:
        parent = None
    base = getattr(parent, "base_env", parent)
    if not isinstance(base, TaskEnvBase):
        raise ValueError(
            f"{type(transform).__name__} must be attached to a TorchTaskEnv or BulletTaskEnv "
            f"(via TransformedEnv), got parent {type(base).__name__}"
        )
    return base


__all__ = ["UniformBallNoise", "task_env_of"]
