"""Goal residuals on the circle: the state error of a revolute coordinate wrapped to ``[-π, π)``.

A pole that is upright at ``θ = 0`` is as upright at ``θ = 2π``; a quadratic cost on the raw
``θ - θ_goal`` would call the second a 4π² error and make the trajectory optimizer swing every
start the same way round. Wrapping the residual of such a coordinate makes the cost
``x̂ᵀQx̂`` (paper eq. TO) periodic in it, with the same gradient ``2Qx̂`` and Gauss–Newton
Hessian ``2Q`` almost everywhere (the wrap's derivative is 1 except on the measure-zero set
``θ - θ_goal = π mod 2π``, the point farthest from the goal, where the cost is continuous).
"""

from __future__ import annotations

import math

import torch

__all__ = ["check_periodic_indices", "goal_residual", "wrap_to_pi"]


def wrap_to_pi(angle: torch.Tensor) -> torch.Tensor:
    """``angle`` mapped into ``[-π, π)`` (``wrap_to_pi(π) = -π``).

    Examples:
        >>> import math, torch
        >>> wrap_to_pi(torch.tensor([0.5, 2 * math.pi - 0.5, -3 * math.pi])).tolist()
        [0.5, -0.5, -3.141592653589793]
    """
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def check_periodic_indices(indices, state_dim: int) -> tuple[int, ...]:
    """Validated, sorted tuple of state indices ``0 <= i < state_dim`` (no duplicates)."""
    out = []
    for i in tuple(indices):
        if isinstance(i, bool) or int(i) != i or not 0 <= int(i) < state_dim:
            raise ValueError(
                f"periodic state index {i!r} must be an integer in [0, {state_dim}), "
                f"got indices {tuple(indices)!r}"
            )
        out.append(int(i))
    if len(set(out)) != len(out):
        raise ValueError(f"periodic state indices must be distinct, got {tuple(indices)!r}")
    return tuple(sorted(out))


def goal_residual(x: torch.Tensor, x_goal: torch.Tensor, periodic: tuple[int, ...] = ()):
    """``x - x_goal`` with the entries ``periodic`` (state indices) wrapped to ``[-π, π)``.

    Examples:
        >>> import math, torch
        >>> goal_residual(torch.tensor([1.0, 2 * math.pi]), torch.zeros(2), (1,)).tolist()
        [1.0, 0.0]
    """
    r = x - x_goal
    if not periodic:
        return r
    idx = torch.as_tensor(periodic, dtype=torch.long, device=r.device)
    return r.index_copy(-1, idx, wrap_to_pi(r.index_select(-1, idx)))
