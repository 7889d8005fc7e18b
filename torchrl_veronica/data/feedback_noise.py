"""``FeedbackNoise``: demonstration minibatches with perturbed states, labelled by the expert's
local feedback law (beyond the paper).

Behaviour cloning fits ``π(x_t) ≈ u_t`` on the demonstrations' states only; a closed loop that
drifts a little off them meets states no sample covers, and its errors compound. The DDP expert
answers there to first order: ``u(x_t + δ) ≈ u_t + K_t δ`` with its box-QP gains
(``teacher.local_feedback_gains``; zero rows for clamped controls). This TorchRL ``Transform`` of
the demonstration replay buffer replaces a ``fraction`` of every sampled minibatch by such
samples: ``δ ~ N(0, diag(std²))`` on the measured joint entries of the state, the observation
recomputed from ``x_t + δ``, the action ``clamp(u_t + K_t δ)`` (Mordatch & Todorov 2014,
"Combining the benefits of function approximation and trajectory optimization", RSS).
It draws from torch's global generator, which the learner re-seeds every epoch, so a resumed run
draws the same perturbations.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from .. import keys

__all__ = ["FeedbackNoise", "perturbed_state_mask"]


def perturbed_state_mask(task) -> torch.Tensor:
    """``bool [nx]``: the state entries :class:`FeedbackNoise` perturbs, the joint positions and
    velocities (``task.state_layout()`` kinds ``q``, ``qd``; never a task flag such as the
    grasp)."""
    return torch.tensor([e["kind"] in ("q", "qd") for e in task.state_layout()])


class FeedbackNoise(Transform):
    """Perturb the first ``fraction`` of each minibatch and relabel it with ``u + K δ``.

    Args:
        task: the ``Task`` (its ``observation(state, goal)`` and control limits).
        std: ``[nx]`` standard deviation of the state perturbation per entry (0 where a state
            entry is never perturbed, e.g. ``σ · demonstration std · perturbed_state_mask``).
        fraction: share of each minibatch replaced (the rows come shuffled, so the first
            ``ceil(fraction · B)`` are a random subset); the rest stay clean demonstrations.

    Keys read: ``"state"``, ``"goal"``, ``"action"``, ``"feedback_gain" [B, nu, nx]``; written:
    ``"observation"``, ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.tasks import make_task
        >>> task = make_task("cartpole_swingup")
        >>> noise = FeedbackNoise(task, torch.full((4,), 0.1, dtype=task.dtype), fraction=1.0)
        >>> td = TensorDict({"state": torch.zeros(3, 4, dtype=task.dtype),
        ...     "goal": torch.zeros(3, 0, dtype=task.dtype),
        ...     "action": torch.zeros(3, 1, dtype=task.dtype),
        ...     "feedback_gain": torch.ones(3, 1, 4, dtype=task.dtype)}, [3])
        >>> out = noise(td.clone())
        >>> bool(torch.allclose(out["action"][:, 0], out["observation"].sum(-1)))
        True
    """

    def __init__(self, task, std: torch.Tensor, *, fraction: float = 0.5) -> None:
        super().__init__(
            in_keys=[keys.STATE, keys.GOAL, keys.ACTION, keys.FEEDBACK_GAIN],
            out_keys=[keys.OBSERVATION, keys.ACTION],
        )
        std = torch.as_tensor(std)
        if std.shape != (task.state_dim,) or not bool((std >= 0).all() & std.isfinite().all()):
            raise ValueError(
                f"std must be {task.state_dim} finite non-negative numbers (one per state "
                f"entry), got shape {tuple(std.shape)}"
            )
        fraction = float(fraction)
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
        self.task, self.fraction = task, fraction
        self.register_buffer("std", std.clone())
        self.register_buffer("low", task.control_low.clone())
        self.register_buffer("high", task.control_high.clone())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [k for k in self.in_keys if k not in tensordict.keys()]
        if missing:
            raise KeyError(
                f"FeedbackNoise needs the demonstrations' {missing} (feedback gains: "
                "teacher.local_feedback_gains)"
            )
        m = math.ceil(self.fraction * tensordict.batch_size[0])
        state = tensordict.get(keys.STATE)
        action = tensordict.get(keys.ACTION)
        gain = tensordict.get(keys.FEEDBACK_GAIN)[:m]
        delta = torch.randn(m, state.shape[-1], dtype=state.dtype) * self.std.to(state)
        moved = state[:m] + delta
        labels = action[:m] + (gain.to(state) @ delta.unsqueeze(-1)).squeeze(-1).to(action)
        labels = torch.maximum(torch.minimum(labels, self.high.to(action)), self.low.to(action))
        goal = tensordict.get(keys.GOAL)[:m]
        obs = tensordict.get(keys.OBSERVATION)
        new_obs = self.task.observation(moved.to(self.task.dtype), goal.to(self.task.dtype))
        tensordict.set(keys.OBSERVATION, torch.cat([new_obs.to(obs), obs[m:]], 0))
        tensordict.set(keys.ACTION, torch.cat([labels, action[m:]], 0))
        return tensordict
