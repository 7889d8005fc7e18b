"""The state :class:`~torchrl_veronica.teacher.box_ddp.BoxDDP` carries through its iterations.

As in Crocoddyl's ``SolverDDP`` (``xs``, ``us``, ``k``, ``K``, ``preg``, ``is_feasible``), but
batched: every field holds all ``B`` problems, and each iteration reads and writes the rows of
the problems that take it (converged ones leave the active set).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from .. import keys

__all__ = ["DDPDirection", "DDPIterate", "DDPProblems", "DDPStep", "rows"]


def rows(t: torch.Tensor | None, idx) -> torch.Tensor | None:
    """``t[idx]``, or ``None`` for an absent term."""
    return None if t is None else t[idx]


@dataclass
class DDPProblems:
    """The ``B`` problems of one solve: initial states, goal states and the ADMM references
    ``x_ref = X^PL − λ_x``, ``u_ref = U^PL − λ_u`` of eq. admm_to (``None`` when absent)."""

    x0: torch.Tensor
    goal: torch.Tensor | None
    x_ref: torch.Tensor | None
    u_ref: torch.Tensor | None

    def select(self, idx):
        """``(goal, x_ref, u_ref)`` of problems ``idx``."""
        return rows(self.goal, idx), rows(self.x_ref, idx), rows(self.u_ref, idx)

    @classmethod
    def from_inputs(
        cls,
        x0,
        targets: TensorDict | None,
        x_goal,
        cost_goal: torch.Tensor | None,
        *,
        state_dim: int,
        control_dim: int,
        horizon: int,
        dtype: torch.dtype,
        device: torch.device,
    ) -> DDPProblems:
        """Check the shapes of a solve's inputs (errors name the argument and the shape
        expected) and cast them to the solver's dtype and device; ``x_goal`` overrides the
        cost's goal ``cost_goal``."""
        nx, nu, T = state_dim, control_dim, horizon
        x0 = torch.as_tensor(x0)
        if x0.ndim != 2 or x0.shape[-1] != nx:
            raise ValueError(f"x0 must have shape [B, {nx}], got {tuple(x0.shape)}")
        x0 = x0.to(dtype=dtype, device=device)
        B = x0.shape[0]
        x_ref = u_ref = None
        if targets is not None:
            for key, shape in (
                (keys.STATE_PL, (B, T + 1, nx)),
                (keys.DUAL_STATE, (B, T + 1, nx)),
                (keys.ACTION_PL, (B, T, nu)),
                (keys.DUAL_ACTION, (B, T, nu)),
            ):
                if key not in targets.keys():
                    raise KeyError(f"targets is missing key {key!r}")
                if tuple(targets[key].shape) != shape:
                    raise ValueError(
                        f"targets[{key!r}] must have shape {shape}, got {tuple(targets[key].shape)}"
                    )
            x_ref = (targets[keys.STATE_PL] - targets[keys.DUAL_STATE]).to(x0)
            u_ref = (targets[keys.ACTION_PL] - targets[keys.DUAL_ACTION]).to(x0)
        goal = None
        if x_goal is not None:
            goal = torch.as_tensor(x_goal).to(x0)
            if goal.shape not in ((nx,), (B, nx)):
                raise ValueError(
                    f"x_goal must have shape [{nx}] or [{B}, {nx}], got {tuple(goal.shape)}"
                )
        elif cost_goal is not None:
            goal = cost_goal.to(x0)
            if goal.ndim == 2 and goal.shape[0] != B:
                raise ValueError(f"cost.x_goal has {goal.shape[0]} problems, x0 has {B}")
        if goal is not None and goal.ndim == 1:
            goal = goal.expand(B, nx)
        return cls(x0, goal, x_ref, u_ref)


@dataclass
class DDPIterate:
    """The solver's state over all ``B`` problems, written in place row by row: trajectory
    ``X [B,T+1,nx]``, ``U [B,T,nu]``, objective ``J``, regularization ``mu``, the last gains
    ``k``, ``K``, FDDP ``gaps`` (``None`` for single shooting) and per-problem flags."""

    X: torch.Tensor
    U: torch.Tensor
    J: torch.Tensor
    mu: torch.Tensor
    k: torch.Tensor
    K: torch.Tensor
    gaps: torch.Tensor | None
    active: torch.Tensor
    feasible: torch.Tensor
    boxed: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor


@dataclass
class DDPDirection:
    """One backward pass of the active problems: gains ``k``, ``K``, the expected-reduction
    terms ``dV1``, ``dV2`` (and FDDP's ``gap_terms``), success ``ok`` and the regularization
    ``mu`` it needed."""

    k: torch.Tensor
    K: torch.Tensor
    dV1: torch.Tensor
    dV2: torch.Tensor
    ok: torch.Tensor
    gap_terms: tuple[torch.Tensor, ...] | None
    mu: torch.Tensor


@dataclass
class DDPStep:
    """The line search's outcome for the active problems: the new ``X``, ``U``, ``J``, whether
    a step was ``accepted`` and its size ``alpha`` (0 where none was)."""

    X: torch.Tensor
    U: torch.Tensor
    J: torch.Tensor
    accepted: torch.Tensor
    alpha: torch.Tensor
