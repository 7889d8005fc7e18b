"""``TorchTaskEnv``: a batched TorchRL env over a task's torch dynamics (fast rollouts)."""

from __future__ import annotations

import torch

from ..tasks import Task
from .task_env_base import TaskEnvBase


class TorchTaskEnv(TaskEnvBase):
    """Batched env stepping ``task.dynamics`` (the nominal model, paper eq. TO constraint).

    The env is stateless in TorchRL's sense: ``step`` starts from the ``"state"`` in its input
    tensordict (falling back to the last state it returned), so editing ``"state"`` between
    steps (``TransitionNoise``) changes the trajectory. Keys and reset behaviour:
    :class:`~torchrl_veronica.envs.task_env_base.TaskEnvBase`.

    Args:
        task: the task (its dynamics, cost, sampler and observation).
        batch_size: number ``B`` of envs stepped together: an int, ``[B]`` or
            ``torch.Size([B])``, as TorchRL envs take it.
        dtype: floating dtype of every tensor (default: the dynamics' dtype).
        device: device of the env (default: the dynamics' device).
        seed: seed of the env's sampler of initial conditions (default: from torch's RNG).

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> env = TorchTaskEnv(make_task("cartpole_swingup"), 4, seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "observation"].shape
        torch.Size([4, 3, 4])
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
        if device is None and isinstance(task, Task):
            device = task.device
        super().__init__(task, batch_size, dtype=dtype, device=device, seed=seed)

    def _advance(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.task.dynamics.step(state, action)


__all__ = ["TorchTaskEnv"]
