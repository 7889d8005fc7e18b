"""The settings each stage of a run depends on (what its checkpoint records, what
``--resume`` and cross-run sharing compare), and the disk space its stages need."""

from __future__ import annotations

from pathlib import Path

import torch

from ..config import PPO, RecipeConfig, config_to_dict
from .builders import LOSS_KEYS, sample_bytes
from .folder import BASELINE, FIRST_SOLVE, variant_stage

__all__ = ["evaluation_bytes", "fingerprints", "first_solve_bytes", "stage_settings"]


def first_solve_bytes(cfg: RecipeConfig, task) -> int:
    """About what the first teacher solve writes (checked before it starts): the
    demonstrations' dump, exact from N, T and the task's sizes (:func:`storage_bytes`), and
    ``initial.pt`` (the ADMM variables, the solution with its feedback gains: an upper
    estimate)."""
    from ..data.demonstration_buffer import storage_bytes

    n, t = cfg.task.num_initial_conditions, task.horizon
    nx, nu, ng = task.state_dim, task.control_dim, task.goal_dim
    item = torch.finfo(task.dtype).bits // 8
    demos = storage_bytes(n * t, sample_bytes(task))
    initial = item * n * (4 * (t + 1) * nx + 5 * t * nu + t * nu * nx + 2 * (nx + ng))
    return demos + initial + (96 << 10)


def stage_settings(cfg: RecipeConfig) -> dict[str, dict | None]:
    """The recipe settings each shareable stage's result depends on (``run_recipe(share_from=)``).

    ``first_solve`` (training starts + the first primal TO update: ``checkpoints/initial.pt``,
    ``demonstrations/initial``) depends on the seed, the task, the teacher and ρx, ρu;
    ``baseline`` (the TO baseline's solve, ``checkpoints/baseline.pt``) on the task's settings,
    the solver's and the evaluation starts' seed and count; ``variant/<v>`` (its finished ADMM
    chain, ``checkpoints/<v>/final.pt``) on everything training reads, of ``loss.*`` only the
    keys :data:`LOSS_KEYS` gives ``v`` (``None``: a variant not known here is never shared).
    Each stage re-seeds torch from these settings alone, so equal settings give equal results.
    """
    d = config_to_dict(cfg)
    teacher = d["teacher"]
    learner = {k: v for k, v in d["learner"].items() if k not in ("progress", "logger")}
    out: dict[str, dict | None] = {
        FIRST_SOLVE: {
            "seed": d["seed"],
            "task": d["task"],
            "teacher": teacher,
            "admm": {k: d["admm"][k] for k in ("rho_x", "rho_u")},
        },
        BASELINE: {
            "task": {k: d["task"][k] for k in ("name", "options")},
            # the baseline is one make_solver solve: the ADMM teacher's chunking does not enter
            "teacher": {
                k: v for k, v in teacher.items() if k not in ("drop_unconverged", "chunk_size")
            },
            # the starts the baseline is solved from (the split's seed)
            "evaluation": {
                "seed": cfg.evaluation.starts_seed,
                "num_initial_conditions": cfg.evaluation.num_initial_conditions,
            },
        },
    }
    training = {k: d[k] for k in ("seed", "task", "teacher", "admm", "policy")}
    for v in cfg.loss.variants:
        takes = LOSS_KEYS.get(v)
        out[variant_stage(v)] = (
            None
            if takes is None
            else {
                **training,
                "learner": learner,
                "loss": {k: d["loss"][k] for k in (*takes, "action_units")},
            }
        )
    return out


def fingerprints(cfg: RecipeConfig) -> dict[str, dict | None]:
    """What each checkpoint records and ``--resume`` checks (:func:`check_settings`): the
    :func:`stage_settings`, with ``variant/ppo`` (seed, task, policy, ppo) and ``evaluation``
    (``evaluation.pt``: every setting the evaluated policies depend on, all but
    ``learner.progress``/``logger``, and the rollouts', not ``evaluation.unstable_factor`` or
    ``plot_joint``, which only the report reads)."""
    out = stage_settings(cfg)
    d = config_to_dict(cfg)
    if PPO in cfg.loss.variants:
        out[variant_stage(PPO)] = {k: d[k] for k in ("seed", "task", "policy", "ppo")}
    learner = {k: v for k, v in d["learner"].items() if k not in ("progress", "logger")}
    report_only = ("unstable_factor", "plot_joint")
    ev = {k: v for k, v in d["evaluation"].items() if k not in report_only}
    out["evaluation"] = {**d, "learner": learner, "evaluation": ev}
    return out


def evaluation_bytes(cfg: RecipeConfig, task, num_policies: int, base_path: Path) -> int:
    """About what an evaluation writes (checked before it starts): the TO baseline's
    ``baseline.pt`` unless there, ``evaluation.pt`` (per-rollout metrics of every policy and
    condition, float64, and traces) and 4 MiB for the report and its plots."""
    n, t = cfg.evaluation.num_initial_conditions, task.horizon
    nx, nu = task.state_dim, task.control_dim
    item = torch.finfo(task.dtype).bits // 8
    conditions = len(cfg.evaluation.conditions)
    baseline = 0 if base_path.is_file() else item * n * ((t + 1) * nx + t * nu * (nx + 2))
    rollouts = 8 * 16 * n * (num_policies + 1) * conditions
    traces = item * ((t + 1) * nx + t * nu) * (num_policies + 1) * conditions
    return baseline + rollouts + traces + (4 << 20)
