"""The ADMM outer loop that wires every layer (paper Algorithm 2): the face of
:mod:`torchrl_veronica.run`.

:func:`run_recipe` takes a recipe from nothing to trained, evaluated and compared policies:

1. N training initial conditions are sampled; the first primal TO update (box-DDP) is solved
   once and shared by every variant (:mod:`~torchrl_veronica.run.first_solve`).
2. Each variant (``none``, ``gaussian``, ``adversarial``, ``stackelberg``, ``jacobian``) runs its
   own ADMM chain from that solve (:class:`~torchrl_veronica.run.chain.ADMMChain`): policy
   update (eq. admm_pl, :class:`PolicyLearner`), primal PL update (eq. xr_update_main), dual
   update (eq. dual_updates), then primal TO (eq. admm_to, warm-started) for the next iteration,
   until Q_BC has not decreased for ``admm.patience`` iterations or ``admm.max_iterations`` is
   reached. The policy of the best Q_BC is kept (``admm.select: last``: the chain runs
   ``max_iterations`` and keeps the last policy; ``validation``: it keeps the policy of the
   lowest mean cost on validation starts, rolled out in the torch model or PyBullet,
   :mod:`~torchrl_veronica.collectors.model_validation`). ``final.pt`` holds every iteration's
   policy (``iteration_policies``) beside the kept one. The ``ppo`` method instead trains by
   interaction (:class:`~torchrl_veronica.training.PPOTrainer`, settings in ``ppo:``): no
   demonstrations, no ADMM.
3. Every variant and the TO baseline (DDP with its gains) are evaluated in PyBullet under the
   disturbance conditions; ``report.md``, ``report.json`` and ``plots/*.png`` are written.

Run folder (:class:`~torchrl_veronica.run.folder.RunFolder`): ``config.yaml`` (resolved
recipe), ``checkpoints/`` (one atomic file per finished stage plus the learner's per-epoch
checkpoint), ``demonstrations/``, ``metrics.jsonl`` (one line per ADMM iteration and variant:
Q_BC, residuals), ``timings.json`` (wall seconds per stage, :func:`stage_timings`), ``logs/``
(TorchRL CSV logs), ``evaluation.pt``, ``report.md``, ``report.json``, ``plots/``.

Resuming: every stage re-seeds torch's RNG from ``(seed, variant, iteration, stage)`` and every
epoch from ``(seed, variant, iteration, epoch)``, so a run killed at any point and resumed with
``resume=True`` redoes only the unfinished stage (or epoch) and ends with exactly the result of an
uninterrupted run.
"""

from __future__ import annotations

from .run import (
    LOSS_KEYS,
    action_scale,
    adopt_stages,
    bc_rmse_per_action,
    build_policy,
    converged_demonstrations,
    evaluate_run,
    evaluation_bytes,
    first_solve_bytes,
    load_baseline,
    load_policies,
    loss_action_scale,
    make_loss,
    normalization_stats,
    observation_scale,
    q_bc,
    report_run,
    report_settings,
    run_recipe,
    stage_settings,
    stage_timings,
    training_cost,
    variant_teacher,
)

__all__ = [
    "LOSS_KEYS",
    "action_scale",
    "adopt_stages",
    "bc_rmse_per_action",
    "build_policy",
    "converged_demonstrations",
    "evaluate_run",
    "evaluation_bytes",
    "first_solve_bytes",
    "load_baseline",
    "load_policies",
    "loss_action_scale",
    "make_loss",
    "normalization_stats",
    "observation_scale",
    "q_bc",
    "report_run",
    "report_settings",
    "run_recipe",
    "stage_settings",
    "stage_timings",
    "training_cost",
    "variant_teacher",
]
