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

from ._utils import derive_seed
from .evaluation.metrics import cumulative_cost, local_lipschitz, total_variation
from .keys import ACTION, CONVERGED, FEEDBACK_GAIN, GOAL, OBSERVATION, REWARD, STATE
from .teacher import SolverSettings, make_solver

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
    "OpenLoopPolicy",
    "TrackingPolicy",
    "evaluate_policies",
    "grasp_traces",
    "make_condition_env",
    "rollout",
    "rollout_metrics",
    "solve_baseline",
]


class OpenLoopPolicy:
    """Replays a fixed control sequence ``actions [B, T, nu]`` (one step per call).

    Examples:
        >>> pi = OpenLoopPolicy(torch.zeros(2, 3, 1))
        >>> pi(TensorDict({}, batch_size=[2]))["action"].shape
        torch.Size([2, 1])
    """

    def __init__(self, actions: torch.Tensor) -> None:
        if actions.dim() != 3:
            raise ValueError(f"actions must be [B, T, nu], got shape {tuple(actions.shape)}")
        self.actions = actions
        self.t = 0

    def _next_step(self) -> int:
        t = min(self.t, self.actions.shape[1] - 1)
        self.t += 1
        return t

    def __call__(self, td: TensorDict) -> TensorDict:
        td.set(ACTION, self.actions[:, self._next_step()])
        return td


class TrackingPolicy(OpenLoopPolicy):
    """DDP's local policy ``u_t = clip(U_t + K_t (x_t − X_t))`` along a solution (one step per
    call); reads the true ``state`` of the TensorDict it is given.

    Args:
        actions: ``U [B, T, nu]``; states: ``X [B, T+1, nx]``; gains: ``K [B, T, nu, nx]``;
        low, high: control bounds ``[nu]`` (the clip keeps ``u`` in the actuator limits).

    Examples:
        >>> pi = TrackingPolicy(torch.zeros(1, 2, 1), torch.zeros(1, 3, 2),
        ...                     torch.ones(1, 2, 1, 2), -torch.ones(1), torch.ones(1))
        >>> pi(TensorDict({"state": torch.tensor([[0.25, 0.5]])}, batch_size=[1]))["action"]
        tensor([[0.7500]])
    """

    def __init__(self, actions, states, gains, low, high) -> None:
        super().__init__(actions)
        B, T, nu = actions.shape
        nx = states.shape[-1]
        if tuple(states.shape) != (B, T + 1, nx):
            raise ValueError(f"states must be [{B}, {T + 1}, nx], got {tuple(states.shape)}")
        if tuple(gains.shape) != (B, T, nu, nx):
            raise ValueError(f"gains must be [{B}, {T}, {nu}, {nx}], got {tuple(gains.shape)}")
        self.states, self.gains = states, gains
        self.low, self.high = torch.as_tensor(low).to(actions), torch.as_tensor(high).to(actions)

    def __call__(self, td: TensorDict) -> TensorDict:
        t = self._next_step()
        x = td.get(STATE).to(self.actions)
        dx = (x - self.states[:, t]).unsqueeze(-1)
        u = self.actions[:, t] + (self.gains[:, t] @ dx).squeeze(-1)
        td.set(ACTION, torch.maximum(torch.minimum(u, self.high), self.low))
        return td


def model_mismatch_masses(task, cfg: EvaluationSettings) -> dict[str, tuple[float, float]]:
    """``{link: (URDF mass, simulated mass)}`` (kg) under the ``model_mismatch`` condition
    (``evaluation.mass_offset``, floored by ``evaluation.mass_floor`` when set:
    :func:`~torchrl_veronica.systems.offset_link_masses`); ``{}`` when the condition is not
    evaluated. Checked before a run trains, so a bad offset fails in seconds, not at the end.

    Raises:
        ValueError: the offset leaves a link without mass (naming the link, its mass and the
            allowed offsets) and no ``evaluation.mass_floor`` is set.
    """
    from .systems import offset_link_masses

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

    from .envs import BulletTaskEnv

    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {list(CONDITIONS)}, got {condition!r}")
    mass_offset = cfg.mass_offset if condition == "model_mismatch" else 0.0
    env = BulletTaskEnv(
        task, num_envs, mass_offset=mass_offset, mass_floor=cfg.mass_floor, seed=cfg.seed
    )
    if condition == "sensor_noise":
        from .envs import SensorNoise

        env = TransformedEnv(env, SensorNoise(cfg.sensor_noise_zeta, share=share))
    elif condition == "transition_noise":
        from .envs import TransitionNoise

        env = TransformedEnv(env, TransitionNoise(cfg.transition_noise_zeta, share=share))
    return env


#: Where a closed-loop rollout of training (DAgger visits, validation) runs: the teacher's torch
#: model or the evaluation simulator.
ROLLOUT_ENVS = ("model", "pybullet")


def make_rollout_env(task, num_envs: int, where: str, *, name: str = "where"):
    """An undisturbed env of ``num_envs`` for a training-side rollout: ``TorchTaskEnv`` for
    ``where="model"``, ``BulletTaskEnv`` (a fresh PyBullet world; close it after) for
    ``"pybullet"``; ``name`` is the setting named in the error for another value."""
    from .envs import BulletTaskEnv, TorchTaskEnv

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


def _trace(task, m: dict, idx: int) -> dict:
    """States and actions of rollout ``idx``; with the dynamics' ``contact_gaps`` (the hopper)
    also the heights ``[T+1, contacts]`` (m) of its contact points (the contact phases)."""
    trace = {"state": m["states"][idx], "action": m["actions"][idx]}
    gaps = getattr(task.dynamics, "contact_gaps", None)
    if gaps is not None:
        trace["contact_gap"] = gaps(m["states"][idx].to(task.dtype)).double()
    return trace


def solve_baseline(task, initial: TensorDict, cfg: SolverSettings) -> TensorDict:
    """Box-DDP (no ADMM terms) from ``initial`` → TensorDict[B] (``state``, ``action``, ...)."""
    solver = make_solver(task, cfg)
    return solver.solve(initial.get(STATE), x_goal=task.goal_state(initial.get(GOAL)))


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
    """Roll every policy out under every condition, plus the open-loop TO baseline.

    Args:
        task: the ``Task``.
        policies: ``{variant: TensorDictModule}``.
        initial: held-out initial conditions TensorDict[B] (``"state"``, ``"goal"``).
        cfg: evaluation settings (conditions, ζ, mass offset, seed).
        baseline: :func:`solve_baseline` output for ``initial``.
        progress: print one line per rollout batch.
        share: ``(start, stop, total)`` when ``initial`` and ``baseline`` are rows
            ``[start, stop)`` of ``total`` held-out starts split over workers
            (:func:`~torchrl_veronica.sharded_evaluation.evaluate_policies_sharded`): the
            noise is that of the whole batch's rows, and the traces come only from the share
            holding ``cfg.plot_index`` (the others return none).

    Returns:
        ``{"baseline": metrics, "rollouts": {condition: {variant: metrics}},
        "traces": {name: {"state", "action"}}}`` with per-rollout metrics ``[B]``; traces are
        the undisturbed rollouts of initial condition ``cfg.plot_index``. Tasks with a grasp
        flag (pick-and-place) add ``"grasp_traces"`` (:func:`grasp_traces`).
    """
    num = initial.batch_size[0]
    steps = task.horizon
    results: dict = {"rollouts": {}, "traces": {}}
    start = 0 if share is None else share[0]
    if share is not None and share[1] - share[0] != num:
        raise ValueError(f"share {share} has {share[1] - share[0]} rows, initial has {num}")
    idx = cfg.plot_index - start
    traces = 0 <= idx < num

    env = make_condition_env(task, num, "undisturbed", cfg, share)
    try:
        torch.manual_seed(derive_seed(cfg.seed, "baseline"))
        open_loop = getattr(cfg, "baseline", "tracking") == "open_loop"
        if not open_loop and FEEDBACK_GAIN in baseline.keys() and STATE in baseline.keys():
            pi = TrackingPolicy(
                baseline.get(ACTION), baseline.get(STATE), baseline.get(FEEDBACK_GAIN),
                task.control_low, task.control_high,
            )  # fmt: skip
        else:  # controls only (or evaluation.baseline = "open_loop"): replay them
            pi = OpenLoopPolicy(baseline.get(ACTION))
        traj = rollout(env, pi, initial, steps)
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
