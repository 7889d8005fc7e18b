"""The PPO baseline's episode end on a finite horizon: the terminal cost and the divergence
stop."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from ...keys import DONE, GOAL, OBSERVATION, REWARD, STATE, TERMINATED, TRUNCATED

__all__ = ["TerminalCostReward"]


class TerminalCostReward(Transform):
    """Episode end for PPO on a finite-horizon task (see :mod:`torchrl_veronica.training.ppo`).

    On each step: where the episode reaches the horizon (``truncated``), subtract the terminal
    cost ``ℓ_f(x_T)`` (if ``terminal_cost``) and mark the step ``terminated``; where the next
    state is non-finite or exceeds ``bound`` in absolute value, mark it ``terminated`` and
    ``done``, set its reward to ``−divergence_cost`` and zero its next state / observation (so
    that no NaN reaches the networks).
    """

    def __init__(self, task, *, terminal_cost: bool, divergence_cost: float, bound: float):
        super().__init__(in_keys=[], out_keys=[])
        self.task = task
        self.terminal_cost = bool(terminal_cost)
        self.divergence_cost = float(divergence_cost)
        self.bound = float(bound)

    def _step(self, tensordict: TensorDictBase, next_td: TensorDictBase) -> TensorDictBase:
        state, reward = next_td.get(STATE), next_td.get(REWARD)
        trunc = next_td.get(TRUNCATED)
        if self.terminal_cost:
            final = self.task.terminal_cost(state, next_td.get(GOAL).to(state)).unsqueeze(-1)
            reward = torch.where(trunc, reward - final.to(reward), reward)
        diverged = (~torch.isfinite(state) | (state.abs() > self.bound)).any(-1, keepdim=True)
        diverged = diverged | ~torch.isfinite(reward)
        reward = torch.where(diverged, reward.new_tensor(-self.divergence_cost), reward)
        if bool(diverged.any()):
            rows = diverged.squeeze(-1)
            for key in (STATE, OBSERVATION):
                value = next_td.get(key).clone()
                value[rows] = 0.0
                next_td.set(key, value)
        next_td.set(REWARD, reward)
        next_td.set(TERMINATED, next_td.get(TERMINATED) | trunc | diverged)
        next_td.set(DONE, next_td.get(DONE) | diverged)
        return next_td

    def _reset(self, tensordict, tensordict_reset):
        return tensordict_reset
