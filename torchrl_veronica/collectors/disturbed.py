"""Disturbed-rollout collection in PyBullet (paper Section 4, "Generalization" / "Robustness").

Every policy variant is rolled out from the same held-out initial conditions, batched over them
(one ``BulletTaskEnv`` with ``num_envs = B``, ``env.rollout``), under the conditions

* ``undisturbed``,
* ``sensor_noise``: uniform ℓ∞ noise of radius ζ on the measured observation (``SensorNoise``),
* ``transition_noise``: uniform ℓ∞ noise of radius ζ on the state transition
  (``TransitionNoise``),
* ``model_mismatch``: every link's mass changed by ``mass_offset`` (paper: −0.25 kg).

The TO baseline is the box-DDP solution from the same initial conditions, played in the
undisturbed simulator with its own feedback gains (``TrackingPolicy``: the locally optimal
policy DDP returns; replayed purely open loop, round-off alone makes an arm holding a pose
drift away within a few seconds, e.g. 0.3 m on kuka3_reach over T = 300); with
``evaluation.baseline = "open_loop"`` (the paper's hopper experiment) its controls are replayed
alone (``OpenLoopPolicy``). The noise streams
are seeded per condition (identical draws for every variant) from the evaluation seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import torch
from tensordict import TensorDict

from .._utils import derive_seed
from ..keys import ACTION, CONVERGED, FEEDBACK_GAIN, GOAL, STATE
from .baseline import OpenLoopPolicy, TrackingPolicy
from .rollout import rollout, rollout_metrics

#: The disturbance conditions a policy is evaluated under (paper Section 4).
CONDITIONS = ("undisturbed", "sensor_noise", "transition_noise", "model_mismatch")


class EvaluationSettings(Protocol):
    """The evaluation settings the rollouts read (``config.EvaluationConfig`` has them all)."""

    conditions: tuple[str, ...]  # a subset of CONDITIONS
    seed: int  # of the noise streams (per condition) and the starts
    sensor_noise_zeta: float
    transition_noise_zeta: float
    mass_offset: float  # kg per link, for model_mismatch
    mass_floor: float | None
    plot_index: int  # the start whose traces are kept
    # optional: baseline ("tracking" when absent, or "open_loop")


__all__ = [
    "CONDITIONS",
    "EvaluationSettings",
    "evaluate_policies",
    "grasp_traces",
    "make_condition_env",
    "model_mismatch_masses",
]


def model_mismatch_masses(task, cfg: EvaluationSettings) -> dict[str, tuple[float, float]]:
    """``{link: (URDF mass, simulated mass)}`` (kg) under the ``model_mismatch`` condition
    (``evaluation.mass_offset``, floored by ``evaluation.mass_floor`` when set:
    :func:`~torchrl_veronica.systems.offset_link_masses`); ``{}`` when the condition is not
    evaluated. Checked before a run trains, so a bad offset fails in seconds, not at the end.

    Raises:
        ValueError: the offset leaves a link without mass (naming the link, its mass and the
            allowed offsets) and no ``evaluation.mass_floor`` is set.
    """
    from ..systems import offset_link_masses

    if "model_mismatch" not in cfg.conditions or getattr(task, "bullet", None) is None:
        return {}
    try:
        return offset_link_masses(
            task.bullet.model,
            cfg.mass_offset,
            cfg.mass_floor,
            names=("evaluation.mass_offset", "evaluation.mass_floor"),
        )
    except ValueError as err:
        raise ValueError(f"task {task.name!r}, condition model_mismatch: {err}") from None


def make_condition_env(task, num_envs: int, condition: str, cfg: EvaluationSettings, share=None):
    """``BulletTaskEnv`` for ``condition`` (with its disturbance transform); ``share``: see
    :func:`evaluate_policies`."""
    from torchrl.envs import TransformedEnv

    from ..envs import BulletTaskEnv

    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {list(CONDITIONS)}, got {condition!r}")
    mass_offset = cfg.mass_offset if condition == "model_mismatch" else 0.0
    env = BulletTaskEnv(
        task, num_envs, mass_offset=mass_offset, mass_floor=cfg.mass_floor, seed=cfg.seed
    )
    if condition == "sensor_noise":
        from ..envs import SensorNoise

        env = TransformedEnv(env, SensorNoise(cfg.sensor_noise_zeta, share=share))
    elif condition == "transition_noise":
        from ..envs import TransitionNoise

        env = TransformedEnv(env, TransitionNoise(cfg.transition_noise_zeta, share=share))
    return env


def _trace(task, m: dict, idx: int) -> dict:
    """States and actions of rollout ``idx``; with the dynamics' ``contact_gaps`` (the hopper)
    also the heights ``[T+1, contacts]`` (m) of its contact points (the contact phases)."""
    trace = {"state": m["states"][idx], "action": m["actions"][idx]}
    gaps = getattr(task.dynamics, "contact_gaps", None)
    if gaps is not None:
        trace["contact_gap"] = gaps(m["states"][idx].to(task.dtype)).double()
    return trace


def evaluate_policies(
    task,
    policies: Mapping[str, torch.nn.Module],
    initial: TensorDict,
    cfg: EvaluationSettings,
    *,
    baseline: TensorDict,
    progress: bool = False,
    share: tuple[int, int, int] | None = None,
) -> dict:
    """Roll every policy out under every condition, plus the TO baseline (undisturbed, where it
    sets the instability threshold, and under every condition, for reference).

    Args:
        task: the ``Task``.
        policies: ``{variant: TensorDictModule}``.
        initial: held-out initial conditions TensorDict[B] (``"state"``, ``"goal"``).
        cfg: evaluation settings (conditions, ζ, mass offset, seed).
        baseline: :func:`solve_baseline` output for ``initial``.
        progress: print one line per rollout batch.
        share: ``(start, stop, total)`` when ``initial`` and ``baseline`` are rows
            ``[start, stop)`` of ``total`` held-out starts split over workers
            (:func:`~torchrl_veronica.collectors.evaluate_policies_sharded`): the
            noise is that of the whole batch's rows, and the traces come only from the share
            holding ``cfg.plot_index`` (the others return none).

    Returns:
        ``{"baseline": metrics, "rollouts": {condition: {variant: metrics}},
        "baseline_rollouts": {condition: metrics}, "traces": {name: {"state", "action"}}}``
        with per-rollout metrics ``[B]`` (``baseline``: undisturbed, with the solve's
        ``ddp_cost`` and ``converged``; ``baseline_rollouts``: the same policy under each
        condition but sensor noise, as the variants, for reference; it sets no threshold);
        traces are the undisturbed rollouts of initial condition ``cfg.plot_index``. Tasks
        with a grasp flag (pick-and-place) add ``"grasp_traces"`` (:func:`grasp_traces`).
    """
    num = initial.batch_size[0]
    steps = task.horizon
    results: dict = {"rollouts": {}, "traces": {}, "baseline_rollouts": {}}
    start = 0 if share is None else share[0]
    if share is not None and share[1] - share[0] != num:
        raise ValueError(f"share {share} has {share[1] - share[0]} rows, initial has {num}")
    idx = cfg.plot_index - start
    traces = 0 <= idx < num

    open_loop = getattr(cfg, "baseline", "tracking") == "open_loop"

    def baseline_policy():  # a fresh one per rollout (it counts its steps)
        if not open_loop and FEEDBACK_GAIN in baseline.keys() and STATE in baseline.keys():
            return TrackingPolicy(
                baseline.get(ACTION), baseline.get(STATE), baseline.get(FEEDBACK_GAIN),
                task.control_low, task.control_high,
            )  # fmt: skip
        return OpenLoopPolicy(baseline.get(ACTION))  # controls only, or "open_loop"

    env = make_condition_env(task, num, "undisturbed", cfg, share)
    try:
        torch.manual_seed(derive_seed(cfg.seed, "baseline"))
        traj = rollout(env, baseline_policy(), initial, steps)
        m = rollout_metrics(task, traj)
    finally:
        env.close()
    if traces:
        results["traces"]["baseline"] = _trace(task, m, idx)
    results["baseline"] = {k: v for k, v in m.items() if k not in ("states", "actions")}
    results["baseline_mode"] = "open_loop" if open_loop else "tracking"
    results["baseline"]["ddp_cost"] = baseline.get("cost").double()
    if hasattr(task, "gait_metrics") and STATE in baseline.keys():  # the plan in the torch model
        plan = task.gait_metrics(baseline.get(STATE), initial.get(GOAL))
        results["baseline"].update({f"plan_{k}": v for k, v in plan.items()})
    if CONVERGED in baseline.keys():  # which solves set the instability threshold
        results["baseline"]["converged"] = baseline.get(CONVERGED).bool().reshape(-1)

    for condition in cfg.conditions:
        results["rollouts"][condition] = {}
        env = make_condition_env(task, num, condition, cfg, share)
        try:
            for variant, policy in policies.items():
                if progress:
                    print(f"[evaluate] {condition}: {variant}", flush=True)
                torch.manual_seed(derive_seed(cfg.seed, condition))
                policy.eval()
                traj = rollout(env, policy, initial, steps)
                m = rollout_metrics(task, traj)
                if condition == "undisturbed" and traces:
                    results["traces"][variant] = _trace(task, m, idx)
                results["rollouts"][condition][variant] = {
                    k: v for k, v in m.items() if k not in ("states", "actions")
                }
            # the TO baseline under the same disturbance (after the variants, with their noise
            # seed): how much of it the teacher's own feedback law withstands. Not under sensor
            # noise: its feedback reads the true state, so that rollout is the undisturbed one.
            if condition == "sensor_noise":
                continue
            torch.manual_seed(derive_seed(cfg.seed, condition))
            m = rollout_metrics(task, rollout(env, baseline_policy(), initial, steps))
            results["baseline_rollouts"][condition] = {
                k: v for k, v in m.items() if k not in ("states", "actions")
            }
        finally:
            env.close()
    if traces and getattr(task.bullet, "flag_index", None) is not None:
        results["grasp_traces"] = grasp_traces(task, policies, initial[idx : idx + 1], cfg)
    return results


def grasp_traces(task, policies: Mapping[str, torch.nn.Module], start: TensorDict, cfg):
    """Each policy from one start, without and with the object (paper Fig. pick_and_place).

    The start's grasp flag is set to 0 and to 1 and both are rolled out together (undisturbed
    PyBullet, the 5 kg payload attached where the flag is 1).

    Args:
        task: a task whose state carries a grasp flag at ``task.bullet.flag_index``.
        policies: ``{variant: TensorDictModule}``.
        start: TensorDict[1] with ``"state"``, ``"goal"``.
        cfg: evaluation settings (its seed).

    Returns:
        ``{variant: {"free": {"state", "action"}, "loaded": {"state", "action"}}}`` with
        ``state [T+1, nx]`` and ``action [T, nu]``.
    """
    flag = task.bullet.flag_index
    if flag is None:
        raise ValueError(f"task {task.name!r} has no grasp flag (task.bullet.flag_index is None)")
    if start.batch_size != torch.Size([1]):
        raise ValueError(f"start must be a TensorDict[1], got batch size {start.batch_size}")
    pair = torch.cat([start, start], 0).select(STATE, GOAL).clone()
    state = pair.get(STATE).clone()
    state[:, flag] = torch.tensor([0.0, 1.0], dtype=state.dtype)
    pair.set(STATE, state)
    out = {}
    env = make_condition_env(task, 2, "undisturbed", cfg)
    try:
        for variant, policy in policies.items():
            torch.manual_seed(derive_seed(cfg.seed, "grasp"))
            policy.eval()
            m = rollout_metrics(task, rollout(env, policy, pair, task.horizon))
            out[variant] = {
                name: {"state": m["states"][k], "action": m["actions"][k]}
                for k, name in enumerate(("free", "loaded"))
            }
    finally:
        env.close()
    return out
