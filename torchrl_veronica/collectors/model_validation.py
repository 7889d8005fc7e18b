"""Policy selection by closed-loop rollouts on validation starts (beyond the paper).

The paper keeps the ADMM iteration of the lowest Q_BC (``admm.select: q_bc``). With DAgger the
aggregated data make Q_BC no measure of progress, and on an unstable manoeuvre (the hopper) a
low imitation error does not mean the policy stays up: what matters is the closed loop.
``admm.select: validation`` rolls every iteration's policy out in the torch model, undisturbed
and batched, from ``admm.validation_starts`` starts of the task's training distribution drawn
with their own seed (``derive_seed(seed, "validation_initial_conditions")``: neither the
training starts nor the held-out evaluation starts, which stay untouched by any choice), and
keeps the policy of the lowest mean task cost (eq. TO's objective, summed over the horizon plus
the terminal cost). The mean, not the median: a fall costs orders of magnitude more than a
landing, so the mean counts the falls.

The rollouts run where ``admm.validation_env`` says: ``"model"`` (the teacher's torch model,
the default) or ``"pybullet"`` (the evaluation simulator, a fresh world per call: the choice
then sees the model gap, which the torch model cannot; still on the validation starts, never
on the evaluation's).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from .._utils import derive_seed
from .rollout import make_rollout_env, rollout, rollout_metrics

__all__ = ["model_rollout_summary", "rollout_summary", "validation_starts"]


def validation_starts(task, num: int, seed: int) -> TensorDict:
    """``num`` initial conditions (``"state"``, ``"goal"``) of ``task`` for policy selection,
    drawn with ``derive_seed(seed, "validation_initial_conditions")``."""
    if int(num) < 1:
        raise ValueError(f"admm.validation_starts must be >= 1, got {num!r}")
    gen = torch.Generator().manual_seed(derive_seed(seed, "validation_initial_conditions"))
    return task.sample(int(num), generator=gen)


def model_rollout_summary(task, policy, starts: TensorDict) -> dict[str, float]:
    """:func:`rollout_summary` in the torch model (``where="model"``)."""
    return rollout_summary(task, policy, starts, where="model")


def rollout_summary(task, policy, starts: TensorDict, where: str = "model") -> dict[str, float]:
    """Roll ``policy`` out from ``starts``, noise-free, ``task.horizon`` steps, in the torch
    model (``where="model"``: ``TorchTaskEnv``) or in PyBullet (``where="pybullet"``:
    ``BulletTaskEnv``, closed afterwards) → ``{"cost_mean", "cost_median", "task_error_mean"}``
    plus ``"upright_percent"`` / ``"reached_percent"`` for tasks with those tests (the hopper).
    A non-finite cost (a diverged rollout) makes the mean ``inf``, never the choice."""
    env = make_rollout_env(task, starts.batch_size[0], where, name="admm.validation_env")
    was_training = policy.training
    policy.eval()
    try:
        m = rollout_metrics(task, rollout(env, policy, starts, task.horizon))
    finally:
        policy.train(was_training)
        if where == "pybullet":
            env.close()
    cost = torch.where(torch.isfinite(m["cost"]), m["cost"], torch.inf)
    out = {
        "cost_mean": float(cost.mean()),
        "cost_median": float(cost.median()),
        "task_error_mean": float(m["task_error"].mean()),
    }
    for flag in ("upright", "reached"):
        if flag in m:
            out[f"{flag}_percent"] = 100.0 * float(m[flag].mean())
    return out
