"""Per-rollout metrics and their aggregates (paper Section 4: cost percentiles, Table 1).

All functions are vectorized over a leading batch of rollouts ``[B]``; time is the second dim.

* cumulative cost ``J = Σ_t ℓ(x_t, u_t) + ℓ_f(x_T)`` (the quadratic task cost),
* unstable flag ``J > factor · max_i J_i^TO`` (the paper caps its plots at 2× the baseline max and
  calls the rollouts above the cap unstable); a non-finite cost is unstable too,
* total variation of the control ``TV = Σ_t ||u_{t+1} − u_t||_1``,
* empirical local Lipschitz constant of the policy along the rollout
  ``L = max_t ||π(o_{t+1}) − π(o_t)||_2 / ||o_{t+1} − o_t||_2`` over the consecutive observation
  pairs the policy actually saw (pairs with ``||Δo|| <= tol`` are skipped).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = [
    "DEFAULT_PERCENTILES",
    "cumulative_cost",
    "local_lipschitz",
    "percentile_curve",
    "summarize",
    "total_variation",
    "unstable_mask",
]

DEFAULT_PERCENTILES = (5, 25, 50, 75, 95)


def _check_rank(name: str, value: torch.Tensor, rank: int) -> None:
    if value.dim() != rank:
        raise ValueError(f"{name} must have {rank} dims, got shape {tuple(value.shape)}")


def cumulative_cost(
    stage_cost: torch.Tensor, terminal_cost: torch.Tensor | None = None
) -> torch.Tensor:
    """``Σ_t stage_cost[:, t] (+ terminal_cost)`` → ``[B]``.

    Examples:
        >>> cumulative_cost(torch.ones(2, 3), torch.tensor([1.0, 0.0])).tolist()
        [4.0, 3.0]
    """
    _check_rank("stage_cost", stage_cost, 2)
    total = stage_cost.sum(-1)
    if terminal_cost is not None:
        total = total + terminal_cost
    return total


def total_variation(actions: torch.Tensor) -> torch.Tensor:
    """Total variation of the control ``Σ_t ||u_{t+1} − u_t||_1`` for ``actions [B, T, nu]``.

    Examples:
        >>> total_variation(torch.tensor([[[0.0], [1.0], [0.0]]])).tolist()
        [2.0]
    """
    _check_rank("actions", actions, 3)
    return (actions[:, 1:] - actions[:, :-1]).abs().sum(dim=(-1, -2))


def local_lipschitz(
    observations: torch.Tensor, actions: torch.Tensor, *, tol: float = 1e-9
) -> torch.Tensor:
    """Empirical local Lipschitz constant ``max_t ||Δa_t|| / ||Δo_t||`` along each rollout.

    Args:
        observations: ``[B, T, obs_dim]`` the policy inputs ``o_t``.
        actions: ``[B, T, nu]`` the policy outputs ``π(o_t)``.
        tol: pairs with ``||o_{t+1} − o_t|| <= tol`` are ignored (0 if no pair is left).

    Examples:
        >>> o = torch.arange(4.0).view(1, 4, 1)
        >>> local_lipschitz(o, 3 * o).tolist()
        [3.0]
    """
    _check_rank("observations", observations, 3)
    _check_rank("actions", actions, 3)
    if observations.shape[:2] != actions.shape[:2]:
        raise ValueError(
            f"observations {tuple(observations.shape)} and actions {tuple(actions.shape)} "
            "must share [B, T]"
        )
    d_obs = torch.linalg.vector_norm(observations[:, 1:] - observations[:, :-1], dim=-1)
    d_act = torch.linalg.vector_norm(actions[:, 1:] - actions[:, :-1], dim=-1)
    valid = d_obs > tol
    ratio = torch.where(valid, d_act / torch.where(valid, d_obs, 1.0), 0.0)
    if ratio.shape[1] == 0:
        return ratio.new_zeros(ratio.shape[0])
    return ratio.amax(-1)


def unstable_mask(cost: torch.Tensor, baseline_max: float, factor: float = 2.0) -> torch.Tensor:
    """``cost > factor · baseline_max`` (or non-finite) → ``bool[B]``."""
    if factor <= 0:
        raise ValueError(f"factor must be > 0, got {factor!r}")
    return ~torch.isfinite(cost) | (cost > factor * float(baseline_max))


def summarize(
    values: torch.Tensor, percentiles: Sequence[float] = DEFAULT_PERCENTILES
) -> dict[str, float]:
    """Aggregate ``values [B]``: mean, std (sample, ddof=1; 0 for B=1), median, min, max, pXX.

    Percentiles use linear interpolation (``numpy.percentile``'s default).
    """
    v = values.detach().double().flatten()
    if v.numel() == 0:
        raise ValueError("values must hold at least one rollout")
    q = torch.tensor([p / 100.0 for p in percentiles], dtype=v.dtype)
    out = {
        "mean": v.mean().item(),
        "std": v.std().item() if v.numel() > 1 else 0.0,
        "median": torch.quantile(v, 0.5).item(),
        "min": v.min().item(),
        "max": v.max().item(),
    }
    for p, val in zip(percentiles, torch.quantile(v, q).tolist(), strict=True):
        out[f"p{p:g}"] = val
    return out


def percentile_curve(values: torch.Tensor, num: int = 101) -> tuple[torch.Tensor, torch.Tensor]:
    """Cost-percentile curve: ``(percent [num], value at that percentile [num])``."""
    v = values.detach().double().flatten()
    pct = torch.linspace(0.0, 100.0, num, dtype=v.dtype)
    return pct, torch.quantile(v, pct / 100.0)
