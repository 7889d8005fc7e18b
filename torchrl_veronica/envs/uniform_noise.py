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
        share: ``(start, stop, total)``: the samples are rows ``[start, stop)`` of a batch of
            ``total`` (a batch split over workers): each draw is made for all ``total`` rows and
            these rows are kept, so every row gets the noise it gets when the batch is whole.

    Examples:
        >>> on = torch.ones(2, dtype=torch.bool)
        >>> whole = UniformBallNoise(0.1, seed=0).sample(torch.zeros(5, 2), on)
        >>> part = UniformBallNoise(0.1, seed=0, share=(1, 3, 5)).sample(torch.zeros(2, 2), on)
        >>> bool((part == whole[1:3]).all())
        True
    """

    def __init__(
        self, zeta: float, seed: int | None = None, *, share: tuple[int, int, int] | None = None
    ) -> None:
        self.zeta = check_nonnegative("zeta", zeta)
        self.seed = seed
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(int(seed))
        self.share = check_share(share)

    def sample(self, like: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``δ`` shaped and typed like ``like``, zero where ``mask [like.shape[-1]]`` is False."""
        shape = like.shape
        if self.share is not None:
            start, stop, total = self.share
            if like.ndim < 1 or shape[0] != stop - start:
                raise ValueError(
                    f"share {self.share} has {stop - start} rows, the batch {tuple(shape)}"
                )
            shape = (total, *shape[1:])
        u = torch.rand(shape, generator=self.generator, dtype=torch.float64)
        if self.share is not None:
            u = u[self.share[0] : self.share[1]]
        delta = (2.0 * u - 1.0) * self.zeta
        delta = delta * mask.to(delta.device, torch.float64)
        return delta.to(dtype=like.dtype, device=like.device)


def check_share(share) -> tuple[int, int, int] | None:
    """``None`` or ``(start, stop, total)`` with ``0 <= start < stop <= total`` (integers)."""
    if share is None:
        return None
    try:
        start, stop, total = (int(v) for v in share)
        ok = tuple(share) == (start, stop, total) and 0 <= start < stop <= total
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(
            f"share must be None or (start, stop, total) with 0 <= start < stop <= total, "
            f"got {share!r}"
        )
    return start, stop, total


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


__all__ = ["UniformBallNoise", "check_share", "task_env_of"]
