"""The TO baseline's rollouts: its box-DDP solve and the policies that play it in the simulator.

``TrackingPolicy`` is the locally optimal policy DDP returns (the solution with its feedback
gains: replayed purely open loop, round-off alone makes an arm holding a pose drift away within
a few seconds, e.g. 0.3 m on kuka3_reach over T = 300); ``OpenLoopPolicy`` replays the controls
alone (``evaluation.baseline = "open_loop"``, the paper's hopper experiment).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from ..keys import ACTION, GOAL, STATE
from ..teacher import SolverSettings, make_solver

__all__ = ["BASELINE_MODES", "OpenLoopPolicy", "TrackingPolicy", "solve_baseline"]

#: How the TO baseline is played in the simulator: with its gains (:class:`TrackingPolicy`) or
#: its controls alone (:class:`OpenLoopPolicy`).
BASELINE_MODES = ("tracking", "open_loop")


class OpenLoopPolicy:
    """Replays a fixed control sequence ``actions [B, T, nu]`` (one step per call).

    Examples:
        >>> pi = OpenLoopPolicy(torch.zeros(2, 3, 1))
        >>> pi(TensorDict({}, batch_size=[2]))["action"].shape
        torch.Size([2, 1])
    """

    def __init__(self, actions: torch.Tensor) -> None:
        if actions.dim() != 3:
            raise ValueError(f"actions must be [B, T, nu], got shape {tuple(actions.shape)}")
        self.actions = actions
        self.t = 0

    def _next_step(self) -> int:
        t = min(self.t, self.actions.shape[1] - 1)
        self.t += 1
        return t

    def __call__(self, td: TensorDict) -> TensorDict:
        td.set(ACTION, self.actions[:, self._next_step()])
        return td


class TrackingPolicy(OpenLoopPolicy):
    """DDP's local policy ``u_t = clip(U_t + K_t (x_t − X_t))`` along a solution (one step per
    call); reads the true ``state`` of the TensorDict it is given.

    Args:
        actions: ``U [B, T, nu]``; states: ``X [B, T+1, nx]``; gains: ``K [B, T, nu, nx]``;
        low, high: control bounds ``[nu]`` (the clip keeps ``u`` in the actuator limits).

    Examples:
        >>> pi = TrackingPolicy(torch.zeros(1, 2, 1), torch.zeros(1, 3, 2),
        ...                     torch.ones(1, 2, 1, 2), -torch.ones(1), torch.ones(1))
        >>> pi(TensorDict({"state": torch.tensor([[0.25, 0.5]])}, batch_size=[1]))["action"]
        tensor([[0.7500]])
    """

    def __init__(self, actions, states, gains, low, high) -> None:
        super().__init__(actions)
        B, T, nu = actions.shape
        nx = states.shape[-1]
        if tuple(states.shape) != (B, T + 1, nx):
            raise ValueError(f"states must be [{B}, {T + 1}, nx], got {tuple(states.shape)}")
        if tuple(gains.shape) != (B, T, nu, nx):
            raise ValueError(f"gains must be [{B}, {T}, {nu}, {nx}], got {tuple(gains.shape)}")
        self.states, self.gains = states, gains
        self.low, self.high = torch.as_tensor(low).to(actions), torch.as_tensor(high).to(actions)

    def __call__(self, td: TensorDict) -> TensorDict:
        t = self._next_step()
        x = td.get(STATE).to(self.actions)
        dx = (x - self.states[:, t]).unsqueeze(-1)
        u = self.actions[:, t] + (self.gains[:, t] @ dx).squeeze(-1)
        td.set(ACTION, torch.maximum(torch.minimum(u, self.high), self.low))
        return td


def solve_baseline(task, initial: TensorDict, cfg: SolverSettings) -> TensorDict:
    """Box-DDP (no ADMM terms) from ``initial`` → TensorDict[B] (``state``, ``action``, ...)."""
    solver = make_solver(task, cfg)
    return solver.solve(initial.get(STATE), x_goal=task.goal_state(initial.get(GOAL)))
