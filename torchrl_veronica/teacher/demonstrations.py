"""The demonstration layout the teacher hands to the learner (docs/architecture.md: teacher → data).

One place builds ``TensorDict[N, T]`` demonstrations from trajectories, so that the ADMM teacher,
the DAgger relabeler and the scripts produce the same keys, dtypes and device.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from .. import keys

__all__ = ["trajectory_demonstrations"]


def trajectory_demonstrations(
    task,
    states: torch.Tensor,
    actions: torch.Tensor,
    goal: torch.Tensor,
    cost: torch.Tensor | None = None,
    *,
    first_trajectory_id: int = 0,
) -> TensorDict:
    """Demonstrations ``[N, T]`` of ``N`` trajectories.

    Args:
        task: the ``Task`` (its ``observation(state, goal)``).
        states: ``[N, T(+1), nx]`` states (the first ``T`` are used).
        actions: ``[N, T, nu]`` expert controls.
        goal: ``[N, ng]`` goals.
        cost: ``[N]`` task cost of each trajectory (``None``: NaN).
        first_trajectory_id: ``trajectory_id`` of the first trajectory.

    Returns:
        TensorDict ``[N, T]`` on the CPU with ``observation``, ``action``, ``goal``, ``state``
        (floating, torch's default dtype), ``trajectory_id``, ``time_index`` (int64) and
        ``cost`` (the trajectory's cost repeated over ``t``).

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> task = make_task("cartpole_swingup", horizon=3)
        >>> td = trajectory_demonstrations(task, torch.zeros(2, 4, 4), torch.zeros(2, 3, 1),
        ...                                torch.zeros(2, 0))
        >>> td.batch_size, td["time_index"][0].tolist()
        (torch.Size([2, 3]), [0, 1, 2])
    """
    n, T = actions.shape[:2]
    X = states[:, :T]
    g = goal.to(X).unsqueeze(1).expand(n, T, -1)
    if cost is None:
        cost = torch.full((n,), float("nan"), dtype=X.dtype, device=X.device)
    fdt = torch.get_default_dtype()
    ids = torch.arange(first_trajectory_id, first_trajectory_id + n, device=X.device)
    return (
        TensorDict(
            {
                keys.OBSERVATION: task.observation(X, g).to(fdt),
                keys.ACTION: actions.to(fdt),
                keys.GOAL: g.to(fdt),
                keys.STATE: X.to(fdt),
                keys.TRAJECTORY_ID: ids.view(n, 1).expand(n, T),
                keys.TIME_INDEX: torch.arange(T, device=X.device).view(1, T).expand(n, T),
                keys.COST: cost.to(device=X.device, dtype=fdt).view(n, 1).expand(n, T),
            },
            batch_size=[n, T],
            device=X.device,
        )
        .to("cpu")
        .clone()
    )
