"""One batched closed-loop rollout of a policy in an env, and its per-rollout metrics."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from ..evaluation.metrics import cumulative_cost, local_lipschitz, total_variation
from ..keys import ACTION, GOAL, OBSERVATION, REWARD, STATE

__all__ = ["ROLLOUT_ENVS", "TAIL_STEPS", "make_rollout_env", "rollout", "rollout_metrics"]


#: Where a closed-loop rollout of training (DAgger visits, validation) runs: the teacher's torch
#: model or the evaluation simulator.
ROLLOUT_ENVS = ("model", "pybullet")


def make_rollout_env(task, num_envs: int, where: str, *, name: str = "where"):
    """An undisturbed env of ``num_envs`` for a training-side rollout: ``TorchTaskEnv`` for
    ``where="model"``, ``BulletTaskEnv`` (a fresh PyBullet world; close it after) for
    ``"pybullet"``; ``name`` is the setting named in the error for another value."""
    from ..envs import BulletTaskEnv, TorchTaskEnv

    if where not in ROLLOUT_ENVS:
        raise ValueError(f"{name} must be one of {list(ROLLOUT_ENVS)}, got {where!r}")
    if where == "pybullet":
        return BulletTaskEnv(task, num_envs, dtype=task.dtype)
    return TorchTaskEnv(task, batch_size=num_envs)


def rollout(env, policy, initial: TensorDict, max_steps: int) -> TensorDict:
    """Roll ``policy`` out from ``initial`` (``"state"``, ``"goal"`` [B]) → TensorDict[B, T]."""
    td0 = env.reset(initial.select(STATE, GOAL).clone())
    with torch.no_grad():
        return env.rollout(
            max_steps=max_steps,
            policy=policy,
            tensordict=td0,
            auto_reset=False,
            break_when_any_done=False,
        )


#: the final steps over which ``wrist_torque_std`` is taken (the paper's torque figure: the hold)
TAIL_STEPS = 100


def rollout_metrics(task, traj: TensorDict) -> dict[str, torch.Tensor]:
    """Per-rollout metrics of a TensorDict[B, T] rollout.

    Returns ``cost`` (Σ stage cost + terminal cost), ``task_error`` (at the final true state),
    ``total_variation`` and ``lipschitz`` (policy outputs vs the observations it saw), all
    ``[B]``, plus ``states [B, T+1, nx]`` and ``actions [B, T, nu]``; for a task with an
    ``upright(state)`` test (the hopper) also ``upright [B]`` (1.0 where the final state is),
    and for one with a ``reached(state, goal)`` test also ``reached [B]`` (1.0 where the final
    state succeeded: the hopper standing at its target), and for one with ``gait_metrics``
    (the hopper) its ``flight_phases``, ``apex_height``, ``forward_distance`` and ``hopped``
    ``[B]``. A task with a grasp flag
    (pick-and-place) adds ``grasp [B]`` (the flag) and ``wrist_torque_std [B]``: the standard
    deviation of the last joint's torque over the last :data:`TAIL_STEPS` steps (N m; 0 for a
    steady hold, large for chatter).
    """
    stage = -traj.get(("next", REWARD))
    stage = stage.reshape(*traj.batch_size[:2])
    states = torch.cat([traj.get(STATE)[:, :1], traj.get(("next", STATE))], dim=1)
    goal = traj.get(GOAL)[:, 0]
    final = states[:, -1]
    actions = traj.get(ACTION)
    cost = cumulative_cost(stage, task.terminal_cost(final, goal.to(final)))
    extra = {}
    if hasattr(task, "upright"):  # e.g. the hopper: still standing at the end?
        extra["upright"] = task.upright(final).double()
    if hasattr(task, "reached"):  # e.g. the hopper: standing at the target at the end?
        extra["reached"] = task.reached(final, goal.to(final)).double()
    if hasattr(task, "gait_metrics"):  # the hopper: flight phases, apex, distance, hopped
        extra.update(task.gait_metrics(states, goal))
    flag = getattr(getattr(task, "bullet", None), "flag_index", None)
    if flag is not None:  # pick-and-place: is the hold at the end steady, free and loaded?
        extra["grasp"] = states[:, 0, flag].double()
        extra["wrist_torque_std"] = actions[:, -TAIL_STEPS:, -1].double().std(dim=1)
    return {
        **extra,
        "cost": cost.double(),
        "task_error": task.task_error(final, goal.to(final)).double(),
        "total_variation": total_variation(actions).double(),
        "lipschitz": local_lipschitz(traj.get(OBSERVATION), actions).double(),
        "states": states,
        "actions": actions,
    }
