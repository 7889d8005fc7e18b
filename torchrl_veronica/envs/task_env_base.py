"""Common TorchRL ``EnvBase`` for a :class:`~torchrl_veronica.tasks.Task`: specs, reset, step.

Subclasses supply the transition (``_advance``) and, for simulators holding their own state,
``_sync`` (write a true state into the simulator). The true state also travels in the
tensordict (``"state"`` is both an observation and a state-spec entry, as in TorchRL's
stateless envs), so a transform that edits ``"state"`` (``TransitionNoise``) changes what the
next step starts from.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..keys import (
    ACTION,
    DONE,
    GOAL,
    OBSERVATION,
    REWARD,
    STATE,
    STEP_COUNT,
    TERMINATED,
    TRUNCATED,
)
from ..tasks import Task

#: TorchRL's key of the rows a partial reset resets.
RESET_KEY = "_reset"


def batch_size_arg(value, name: str = "batch_size") -> int:
    """The number ``B`` of envs from an int, a one-entry list/tuple or a ``torch.Size([B])``
    (what TorchRL envs take as ``batch_size``); a ``ValueError`` naming ``value`` otherwise.

    Examples:
        >>> batch_size_arg(4), batch_size_arg([4]), batch_size_arg(torch.Size([4]))
        (4, 4, 4)
    """
    given = value
    if isinstance(value, (list, tuple)):  # torch.Size is a tuple
        if len(value) != 1:
            raise ValueError(
                f"{name} must be one positive integer B (an int, [B] or torch.Size([B])): "
                f"these envs are batched along one dimension, got {given!r}"
            )
        value = value[0]
    if isinstance(value, torch.Tensor) and value.numel() == 1 and not value.is_floating_point():
        value = value.item()
    try:
        ok = not isinstance(value, bool) and int(value) == value and int(value) >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(
            f"{name} must be a positive integer B (an int, [B] or torch.Size([B])), got {given!r}"
        )
    return int(value)


class TaskEnvBase(EnvBase):
    """Batched env over a task: ``reward = -stage_cost(x_t, u_t)``, truncated at the horizon.

    Keys: ``observation [B, obs_dim]`` (policy input, ``task.observation``), ``state [B, nx]``
    (true state), ``goal [B, ng]``, ``step_count [B, 1]``, ``action [B, nu]`` (clipped into
    the control box before it is applied and costed), ``reward [B, 1]``,
    ``done``/``terminated``/``truncated [B, 1]`` (``terminated`` is always ``False``).

    ``reset(td)`` uses ``"state"`` / ``"goal"`` from ``td`` where present (rows selected by
    ``"_reset"`` if given) and samples the rest from the task with the env's generator
    (``set_seed``; by default seeded from torch's global RNG).
    """

    def __init__(
        self,
        task: Task,
        batch_size: int | list[int] | torch.Size,
        *,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
        seed: int | None = None,
    ) -> None:
        if not isinstance(task, Task):
            raise ValueError(f"task must be a torchrl_veronica.tasks.Task, got {type(task)}")
        batch_size = batch_size_arg(batch_size, "batch_size")
        super().__init__(batch_size=torch.Size([batch_size]), device=device)
        self.task = task
        self.dtype = task.dtype if dtype is None else dtype
        if not self.dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {self.dtype}")
        self._generator = torch.Generator()
        if seed is None:
            seed = int(torch.randint(0, 2**62, (), dtype=torch.int64).item())
        self._generator.manual_seed(int(seed))
        self._make_specs()
        n, nx, ng = batch_size, task.state_dim, task.goal_dim
        kw = {"dtype": self.dtype, "device": self.device}
        # Last true state / goal / step count handed out (used when a td lacks them).
        self._state = torch.zeros(n, nx, **kw)
        self._goal = torch.zeros(n, ng, **kw)
        self._count = torch.zeros(n, 1, dtype=torch.int64, device=self.device)
        self._low = task.control_low.to(**kw)
        self._high = task.control_high.to(**kw)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        task, bs, dt = self.task, self.batch_size, self.dtype
        dev = self.device
        state = Composite(
            {
                STATE: Unbounded((*bs, task.state_dim), dtype=dt, device=dev),
                GOAL: Unbounded((*bs, task.goal_dim), dtype=dt, device=dev),
                STEP_COUNT: Bounded(
                    0, torch.iinfo(torch.int64).max, (*bs, 1), dtype=torch.int64, device=dev
                ),
            },
            shape=bs,
            device=dev,
        )
        obs = state.clone()
        obs[OBSERVATION] = Unbounded((*bs, task.obs_dim), dtype=dt, device=dev)
        self.observation_spec = obs
        self.state_spec = state
        self.action_spec = Bounded(
            low=task.control_low.to(dt).expand(*bs, task.control_dim).to(dev),
            high=task.control_high.to(dt).expand(*bs, task.control_dim).to(dev),
            shape=(*bs, task.control_dim),
            dtype=dt,
            device=dev,
        )
        self.reward_spec = Unbounded((*bs, 1), dtype=dt, device=dev)
        self.full_done_spec = Composite(
            {
                k: Categorical(2, (*bs, 1), dtype=torch.bool, device=dev)
                for k in (DONE, TERMINATED, TRUNCATED)
            },
            shape=bs,
            device=dev,
        )

    # ------------------------------------------------------------------ hooks
    def _advance(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One transition of the whole batch: ``x_{t+1}`` from ``x_t`` and the clipped ``u_t``."""
        raise NotImplementedError

    def _sync(self, state: torch.Tensor, rows: torch.Tensor) -> None:
        """Write ``state[rows]`` into the simulator (no-op for a pure torch env)."""

    def set_true_state(self, state: torch.Tensor) -> None:
        """Overwrite the true state of every env (e.g. for transition noise), ``state [B, nx]``.

        The simulator (if any) is updated at once; the next ``step`` must be given the same
        ``"state"`` (or none) in its tensordict.
        """
        state = self._as_batch(STATE, state, self.task.state_dim)
        changed = (state != self._state).any(-1)
        if bool(changed.any()):
            self._sync(state, changed)
        self._state = state.detach().clone()

    # ------------------------------------------------------------------ helpers
    def _as_batch(self, name: str, value: torch.Tensor, dim: int) -> torch.Tensor:
        value = torch.as_tensor(value)
        shape = (*self.batch_size, dim)
        if tuple(value.shape) != shape:
            raise ValueError(f"{name!r} must have shape {shape}, got {tuple(value.shape)}")
        return value.to(dtype=self.dtype, device=self.device)

    def _outputs(self, state, goal, count) -> dict:
        return {
            OBSERVATION: self.task.observation(state, goal),
            STATE: state,
            GOAL: goal,
            STEP_COUNT: count,
        }

    def _done(self, count: torch.Tensor) -> dict:
        trunc = count >= self.task.horizon
        return {DONE: trunc.clone(), TERMINATED: torch.zeros_like(trunc), TRUNCATED: trunc}

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        rows = torch.ones(n, dtype=torch.bool, device=self.device)
        if tensordict is not None and RESET_KEY in tensordict.keys():
            rows = tensordict.get(RESET_KEY).reshape(n).to(device=self.device, dtype=torch.bool)
        k = int(rows.sum())
        state, goal = self._state.clone(), self._goal.clone()
        if k:
            fresh = self.task.sample(k, generator=self._generator)
            state[rows] = fresh.get(STATE).to(state)
            goal[rows] = fresh.get(GOAL).to(goal)
        if tensordict is not None:
            for key, target, dim in (
                (STATE, state, self.task.state_dim),
                (GOAL, goal, self.task.goal_dim),
            ):
                if key in tensordict.keys():
                    given = self._as_batch(key, tensordict.get(key), dim)
                    target[rows] = given[rows]
        count = self._count.clone()
        count[rows] = 0
        if k:
            self._sync(state, rows)
        self._state, self._goal, self._count = state.detach(), goal.detach(), count
        out = self._outputs(state.clone(), goal.clone(), count.clone())
        out.update(self._done(count))
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        task = self.task
        action = self._as_batch(ACTION, tensordict.get(ACTION), task.control_dim)
        action = torch.maximum(torch.minimum(action, self._high), self._low)
        state = tensordict.get(STATE, None)
        if state is None:
            state = self._state
        else:
            state = self._as_batch(STATE, state, task.state_dim)
            changed = (state != self._state).any(-1)
            if bool(changed.any()):  # the state was edited outside (e.g. a transform)
                self._sync(state, changed)
        goal = tensordict.get(GOAL, None)
        goal = self._goal if goal is None else self._as_batch(GOAL, goal, task.goal_dim)
        count = tensordict.get(STEP_COUNT, None)
        count = self._count if count is None else count.reshape(self._count.shape).to(self._count)
        reward = -task.stage_cost(state, action, goal).unsqueeze(-1)
        nxt = self._advance(state, action).to(dtype=self.dtype, device=self.device)
        count = count + 1
        # detached caches: a rollout never keeps an autograd graph alive through the env
        self._state, self._goal, self._count = nxt.detach(), goal.detach(), count
        out = self._outputs(nxt.clone(), goal.clone(), count.clone())
        out[REWARD] = reward.to(self.dtype)
        out.update(self._done(count))
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.randint(0, 2**62, (), dtype=torch.int64).item())
        self._generator.manual_seed(int(seed))


__all__ = ["TaskEnvBase"]
