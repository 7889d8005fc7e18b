"""Collectors: batched closed-loop rollouts of policies, and what is measured on them.

A collector performs disturbed rollouts (paper Section 4): every policy from the same held-out
starts, under the disturbance ``CONDITIONS``, beside the TO baseline.

* :mod:`.rollout`: one batched rollout (:func:`rollout`) in the torch model or PyBullet, and its
  per-rollout metrics (:func:`rollout_metrics`);
* :mod:`.baseline`: the TO baseline's solve and its policies (:class:`TrackingPolicy`,
  :class:`OpenLoopPolicy`);
* :mod:`.disturbed`: the disturbed-rollout collector (:func:`evaluate_policies`, the
  ``EvaluationSettings`` Protocol it reads, the ``model_mismatch`` masses, grasp traces);
* :mod:`.sharded_evaluation`: that evaluation split over Ray workers;
* :mod:`.model_validation`: the validation rollouts of ``admm.select: validation``.

None of them imports ``config``: they read the settings objects they are given.
"""

from .baseline import BASELINE_MODES, OpenLoopPolicy, TrackingPolicy, solve_baseline
from .disturbed import (
    CONDITIONS,
    EvaluationSettings,
    evaluate_policies,
    grasp_traces,
    make_condition_env,
    model_mismatch_masses,
)
from .model_validation import model_rollout_summary, rollout_summary, validation_starts
from .rollout import ROLLOUT_ENVS, TAIL_STEPS, make_rollout_env, rollout, rollout_metrics
from .sharded_evaluation import evaluate_policies_sharded

__all__ = [
    "BASELINE_MODES",
    "CONDITIONS",
    "ROLLOUT_ENVS",
    "TAIL_STEPS",
    "EvaluationSettings",
    "OpenLoopPolicy",
    "TrackingPolicy",
    "evaluate_policies",
    "evaluate_policies_sharded",
    "grasp_traces",
    "make_condition_env",
    "make_rollout_env",
    "model_mismatch_masses",
    "model_rollout_summary",
    "rollout",
    "rollout_metrics",
    "rollout_summary",
    "solve_baseline",
    "validation_starts",
]
