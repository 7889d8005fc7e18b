"""The disturbed-rollout evaluation (paper Section 4) split over Ray workers.

Each of ``num_workers`` Ray tasks runs :func:`~torchrl_veronica.collectors.evaluate_policies`
on a contiguous share of the held-out starts (its own PyBullet client with that many robots),
with the TO baseline's rows of that share; the noise of the sensor and transition conditions is
drawn for the whole batch and each share keeps its rows, so the merged results are those of the
evaluation in one piece. Recipes select it with ``teacher.backend: ray``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict

from ..teacher.sharded_solver import contiguous_shares, init_ray, ray_map

if TYPE_CHECKING:
    from .disturbed import EvaluationSettings

__all__ = ["evaluate_policies_sharded"]


def _evaluate_share(task, policies, initial, cfg, baseline, share):
    from .disturbed import evaluate_policies

    return evaluate_policies(task, policies, initial, cfg, baseline=baseline, share=share)


def _concat(parts: list):
    """Concatenate matching nests of ``[b]`` tensors along the first dimension."""
    if isinstance(parts[0], Mapping):
        return {k: _concat([p[k] for p in parts]) for k in parts[0]}
    return torch.cat(parts, 0)


def evaluate_policies_sharded(
    task,
    policies: Mapping[str, torch.nn.Module],
    initial: TensorDict,
    cfg: EvaluationSettings,
    *,
    baseline: TensorDict,
    num_workers: int,
    address: str | None = None,
    num_cpus_per_worker: int = 1,
    progress: bool = False,
) -> dict:
    """:func:`~torchrl_veronica.collectors.evaluate_policies` with the starts split over
    ``num_workers`` Ray tasks (contiguous shares); returns the same dict.

    Args:
        task, policies, initial, cfg, baseline: as for ``evaluate_policies``.
        num_workers: number of Ray tasks (at most one per start).
        address: Ray address used when no Ray session is running in this process
            (:func:`~torchrl_veronica.teacher.sharded_solver.init_ray`).
        num_cpus_per_worker: CPUs (and torch threads) per task.
        progress: print one line when the shares are sent.
    """
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be an integer >= 1, got {num_workers!r}")
    n = initial.batch_size[0]
    if baseline.batch_size[:1] != torch.Size([n]):
        raise ValueError(f"baseline must be a TensorDict[{n}], got {tuple(baseline.batch_size)}")
    shares = contiguous_shares(n, num_workers)
    if progress:
        print(f"[evaluate] {n} starts in {len(shares)} Ray shares", flush=True)
    ray = init_ray(address)
    task_ref, policies_ref = ray.put(task), ray.put(dict(policies))
    args = [
        (task_ref, policies_ref, initial[s], cfg, baseline[s], (s.start, s.stop, n)) for s in shares
    ]
    parts = ray_map(_evaluate_share, args, num_cpus=num_cpus_per_worker, address=address)
    owner = next(p for p in parts if p["traces"])  # the share holding cfg.plot_index
    out = {
        "rollouts": _concat([p["rollouts"] for p in parts]),
        "traces": owner["traces"],
        "baseline": _concat([p["baseline"] for p in parts]),
        "baseline_rollouts": _concat([p["baseline_rollouts"] for p in parts]),
    }
    if "grasp_traces" in owner:
        out["grasp_traces"] = owner["grasp_traces"]
    if "baseline_mode" in owner:  # evaluation.baseline: "tracking" or "open_loop"
        out["baseline_mode"] = owner["baseline_mode"]
    return out
