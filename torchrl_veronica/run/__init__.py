"""A run of a recipe, from nothing to trained, evaluated and reported policies (paper
Algorithm 2), as a package of stages.

* :mod:`.folder`: :class:`RunFolder` (every path of a run folder), :class:`ChainStage`, the
  stage clock (``timings.json``) and the log line;
* :mod:`.builders`: the task, policy, losses, teacher, buffer and logger a recipe builds;
* :mod:`.settings`: what each stage depends on (checkpoints, ``--resume``, sharing);
* :mod:`.first_solve`: the N training starts and the first primal TO update, shared;
* :mod:`.chain`: one variant's ADMM chain, one method per stage; :mod:`.selection`: when it
  stops and which iteration it keeps; :mod:`.ppo`: the PPO baseline;
* :mod:`.sharing`: finished stages linked from earlier runs (``veronica sweep``);
* :mod:`.evaluate`: the policies, the TO baseline and the PyBullet evaluation;
* :mod:`.report`: the reports of a run and across its seeds;
* :mod:`.recipe`: :func:`run_recipe`, one run per seed, the run folder's preparation;
* :mod:`.sweep`: :func:`run_sweep`, one run per value of a recipe key (``veronica sweep``);
* :mod:`.policy_loading`: :func:`load_policy`, a finished run's policy by variant and seed.

Resuming: every stage re-seeds torch's RNG from ``(seed, variant, iteration, stage)`` and every
epoch from ``(seed, variant, iteration, epoch)``, so a run killed at any point and resumed with
``resume=True`` redoes only the unfinished stage (or epoch) and ends with exactly the result of an
uninterrupted run.
"""

from .builders import (
    LOSS_KEYS,
    action_scale,
    bc_rmse_per_action,
    build_policy,
    converged_demonstrations,
    loss_action_scale,
    make_logger,
    make_loss,
    make_task,
    make_teacher,
    normalization_stats,
    observation_scale,
    q_bc,
    variant_teacher,
)
from .chain import ADMMChain, run_variant
from .evaluate import evaluate_run, evaluation_overrides, load_baseline, load_policies
from .first_solve import first_solve
from .folder import ChainStage, RunFolder, default_run_dir, log, stage_timings
from .policy_loading import final_checkpoint, load_policy, resolve_run, run_task
from .recipe import run_recipe, seed_config
from .report import report_run, report_settings, training_cost
from .selection import SELECT_SCORE
from .settings import evaluation_bytes, first_solve_bytes, stage_settings
from .sharing import adopt_stages, derive_shorter_chain
from .sweep import report_sweep, run_sweep

__all__ = [
    "LOSS_KEYS",
    "SELECT_SCORE",
    "ADMMChain",
    "ChainStage",
    "RunFolder",
    "action_scale",
    "adopt_stages",
    "bc_rmse_per_action",
    "build_policy",
    "converged_demonstrations",
    "default_run_dir",
    "derive_shorter_chain",
    "evaluate_run",
    "evaluation_bytes",
    "evaluation_overrides",
    "final_checkpoint",
    "first_solve",
    "first_solve_bytes",
    "load_baseline",
    "load_policies",
    "load_policy",
    "log",
    "loss_action_scale",
    "make_logger",
    "make_loss",
    "make_task",
    "make_teacher",
    "normalization_stats",
    "observation_scale",
    "q_bc",
    "report_run",
    "report_settings",
    "report_sweep",
    "resolve_run",
    "run_recipe",
    "run_sweep",
    "run_task",
    "run_variant",
    "seed_config",
    "stage_settings",
    "stage_timings",
    "training_cost",
    "variant_teacher",
]
