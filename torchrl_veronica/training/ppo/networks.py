"""The PPO baseline's networks: the deterministic evaluation policy (the actor's mode) and the
time-aware critic."""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["TimeAwareValue", "make_ppo_policy"]


def make_ppo_policy(task, *, kind="mlp", hidden=(64, 64), activation="tanh"):
    """The deterministic PPO policy ``"observation" -> "action"`` (the actor's mode).

    ``make_policy(kind, obs_dim, nu, normalize=True, action_low, action_high)`` with unit action
    statistics: ``module[0]`` is ``Sequential(Standardize, net, Destandardize)`` (the pre-tanh
    location μ of the actor's ``TanhNormal``) and ``module[1]`` the ``TanhSquash`` onto the
    control box. A saved ``state_dict`` of it is a self-contained evaluation policy.
    """
    from ...modules import make_policy

    policy = make_policy(
        kind,
        task.obs_dim,
        task.control_dim,
        hidden=tuple(hidden),
        activation=activation,
        action_low=task.control_low,
        action_high=task.control_high,
        normalize=True,
    )
    return policy.to(task.dtype)


class TimeAwareValue(nn.Module):
    """``V(o, t) = net([(o − m)/s, t/T])``: the critic also sees the time step (Pardo et al.
    2018, "Time limits in RL"): on a finite horizon with a terminal cost the value depends on
    the time to go, which the (time-invariant) policy's observation lacks. Only the critic
    sees it; the evaluated policy is ``π(o)``."""

    def __init__(self, standardize: nn.Module, net: nn.Module, horizon: int) -> None:
        super().__init__()
        self.standardize, self.net, self.horizon = standardize, net, int(horizon)

    def forward(self, observation: torch.Tensor, step_count: torch.Tensor) -> torch.Tensor:
        z = self.standardize(observation)
        t = step_count.to(z) / self.horizon
        return self.net(torch.cat([z, t], -1))
