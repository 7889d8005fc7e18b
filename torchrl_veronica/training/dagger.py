"""DAgger with the DDP expert: relabel states the policy visits (an option beyond the paper).

Behaviour cloning on TO trajectories sees only the expert's state distribution; a policy that
drifts off it meets states it never saw (covariate shift, Ross et al. 2011).
:class:`DaggerRelabeler`
rolls the current policy out in the teacher's own torch model from the training initial
conditions (batched, ``TorchTaskEnv``; optionally under uniform transition noise, so that it
also visits the states a disturbance pushes it to; or, beyond the paper, in the PyBullet
simulator, ``rollout_env="pybullet"``, so that it visits the states the model gap pushes it to),
measures how far its states are from the
demonstration states, picks ``states_per_trajectory`` visited states per rollout at uniformly
drawn times (before the rollout falls, for tasks with an upright test: :func:`relabel_times`),
and solves a full-horizon box-DDP problem from each (same goal). The DDP starts from
the task's warm start (``warm_start="task"``) or from the policy's own continuation
(``warm_start="policy"``: the controls the policy applies when rolled out from that state in the
model, so the expert corrects what the learner does; for tasks whose warm start is a designed
manoeuvre, e.g. the hopper's hop, that is wrong from a mid-manoeuvre state) or from the rest of
the demonstration the rollout follows (``warm_start="demonstration"``: the controls ``U_t..U_T−1``
of the TO trajectory from the same initial condition, padded with its last control: the
expert's own plan from where the policy is, so that the re-solve stays near that plan rather
than near what the policy does; a policy warm start can settle the expert into the policy's
failure, e.g. a hopper that stands where it started). The converged
solutions are new demonstrations ``[M, T]`` that the learner aggregates with the ADMM ones: the
time-invariant policy then imitates the receding-horizon expert on its own state distribution.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from .. import keys
from ..collectors import ROLLOUT_ENVS, make_rollout_env, rollout
from ..modules import standardization_stats
from ..teacher.demonstrations import trajectory_demonstrations

__all__ = [
    "RELABEL_STARTS",
    "WARM_STARTS",
    "DaggerRelabeler",
    "covariate_shift",
    "relabel_initial_conditions",
    "relabel_times",
]

#: Warm starts of the relabel solves (:class:`DaggerRelabeler`).
WARM_STARTS = ("task", "policy", "demonstration", "best")
#: Where the visiting rollouts start (``admm.relabel_starts``, :func:`relabel_initial_conditions`).
RELABEL_STARTS = ("training", "fresh")
#: Warm starts tried by ``warm_start="best"`` (the lowest-cost solution is kept).
BEST_OF = ("task", "policy", "demonstration")
#: Environments of the visiting rollouts (:class:`DaggerRelabeler`).


def demonstration_continuation(actions: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """The rest of each demonstration from a relabel time, padded with its last control.

    Args:
        actions: ``[N, T, nu]`` demonstration controls, one trajectory per initial condition.
        times: ``[N, k]`` integer times in ``[0, T)``.

    Returns:
        ``[N·k, T, nu]``: row ``(i, j)`` is ``U_i[t], …, U_i[T−1], U_i[T−1], …`` with
        ``t = times[i, j]`` (the ``"demonstration"`` warm start of :class:`DaggerRelabeler`).

    Examples:
        >>> u = torch.arange(3.0).reshape(1, 3, 1)
        >>> demonstration_continuation(u, torch.tensor([[0, 2]]))[..., 0]
        tensor([[0., 1., 2.],
                [2., 2., 2.]])
    """
    n, T = actions.shape[:2]
    k = times.shape[1]
    idx = (times.unsqueeze(-1) + torch.arange(T, device=times.device)).clamp(max=T - 1)
    rows = torch.arange(n, device=times.device).view(n, 1, 1).expand(n, k, T)
    return actions[rows, idx.to(actions.device)].reshape(n * k, T, actions.shape[-1])


def relabel_initial_conditions(
    task, training: TensorDict, starts: str, generator: torch.Generator | None = None
) -> TensorDict:
    """Where the DAgger rollouts of one ADMM iteration start.

    ``starts="training"``: the training initial conditions ``training`` themselves (Ross et
    al.'s DAgger on the demonstrations' starts). ``"fresh"``: as many new ones, drawn from the
    task's start distribution with ``generator`` (one draw per ADMM iteration, beyond the
    paper): a policy fits its training starts and fails between them, so rollouts from its
    training starts rarely visit the states it fails at; rollouts from new starts do, and the
    expert labels them (the cart-pole's near-miss swings, ``docs/reproduction.md`` §19).

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> task = make_task("kuka3_reach", horizon=5)
        >>> train = task.sample(3, generator=torch.Generator().manual_seed(0))
        >>> relabel_initial_conditions(task, train, "training") is train
        True
        >>> new = relabel_initial_conditions(task, train, "fresh", torch.Generator().manual_seed(1))
        >>> new.batch_size, bool((new["state"] != train["state"]).any())
        (torch.Size([3]), True)
    """
    if starts == "training":
        return training
    if starts != "fresh":
        raise ValueError(f"starts must be one of {list(RELABEL_STARTS)}, got {starts!r}")
    return task.sample(int(training.batch_size[0]), generator=generator)


def relabel_times(
    task, states: torch.Tensor, k: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """``[N, k]`` times at which visited states are relabeled, uniform in ``[1, T)``.

    For a task with an ``upright(state)`` test (the hopper), only in ``[1, t_fall)`` with
    ``t_fall`` the first time the rollout is not upright (a fallen robot is no state to label:
    the expert cannot recover it, and such states lie far from every demonstration); a rollout
    that falls at ``t = 1`` is relabeled at 1.

    Examples:
        >>> t = relabel_times(object(), torch.zeros(2, 6, 3), 4, torch.Generator().manual_seed(0))
        >>> t.shape, bool(((t >= 1) & (t < 5)).all())
        (torch.Size([2, 4]), True)
    """
    n, T = states.shape[0], states.shape[1] - 1
    if not hasattr(task, "upright"):
        return torch.randint(1, T, (n, k), generator=generator)
    up = task.upright(states[:, 1:T]).cpu()  # times 1 .. T-1
    fallen = ~up
    limit = torch.where(fallen.any(1), fallen.float().argmax(1) + 1, torch.full((n,), T))
    span = (limit - 1).clamp(min=1).unsqueeze(1)  # [1, limit) has limit - 1 times
    u = torch.rand(n, k, generator=generator, dtype=torch.float64)
    return 1 + (u * span).long().clamp(max=span - 1)


def _finite_solution(sol: TensorDict) -> torch.Tensor:
    """``bool [M]``: the solution's states and controls are all finite."""
    ok = torch.isfinite(sol.get(keys.STATE)).flatten(1).all(-1)
    return ok & torch.isfinite(sol.get(keys.ACTION)).flatten(1).all(-1)


def covariate_shift(visited: torch.Tensor, demo: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Per visited state, the distance to the nearest demonstration state in ``scale`` units.

    Args:
        visited: ``[M, nx]`` states the policy visited.
        demo: ``[K, nx]`` demonstration states.
        scale: ``[nx]`` per-entry scale (e.g. the demonstrations' std).

    Returns:
        ``[M]`` ``min_k ‖(visited − demo_k) / scale‖``, computed in chunks of 4096 visited states;
        ``inf`` for a visited state with a non-finite entry (a diverged rollout is infinitely far
        from the data, so a median over the batch stays a number, not NaN).

    Examples:
        >>> covariate_shift(torch.tensor([[1.0, 0.0]]), torch.zeros(3, 2), torch.ones(2))
        tensor([1.])
        >>> covariate_shift(torch.tensor([[float("nan"), 0.0]]), torch.zeros(3, 2), torch.ones(2))
        tensor([inf])
    """
    v, d = visited / scale, demo / scale
    finite = torch.isfinite(v).all(-1)
    v = torch.where(finite.unsqueeze(-1), v, torch.zeros_like(v))
    out = [torch.cdist(v[i : i + 4096], d).amin(-1) for i in range(0, v.shape[0], 4096)]
    dist = torch.cat(out) if out else v.new_zeros(0)
    return torch.where(finite, dist, torch.inf)


class DaggerRelabeler:
    """Relabel policy-visited states with box-DDP solutions (DAgger, Ross et al. 2011).

    Args:
        task: the ``Task``.
        solver: a :class:`~torchrl_veronica.teacher.BoxDDP` for the task (no ADMM targets are
            passed: the expert is the plain TO of eq. TO).
        states_per_trajectory: visited states relabeled per training rollout.
        drop_unconverged: keep only converged DDP solutions.
        warm_start: ``"task"`` (the solver's own warm start), ``"policy"`` (the policy's
            closed-loop continuation from each relabeled state, rolled out in the model) or
            ``"demonstration"`` (the rest of the demonstration from the same initial condition:
            :func:`demonstration_continuation`; :meth:`relabel` then needs ``demo_actions``) or
            ``"best"`` (all three solved, per state the finite solution of the lowest cost
            kept: a multi-start expert at three times the solves; needs ``demo_actions``).
        rollout_noise: radius ζ of uniform ℓ∞ transition noise on the visiting rollouts (0: none;
            :class:`~torchrl_veronica.envs.TransitionNoise`, drawn from torch's global RNG).
        rollout_env: where the visiting rollouts run: ``"model"`` (the teacher's torch model,
            :class:`~torchrl_veronica.envs.TorchTaskEnv`) or ``"pybullet"``
            (:class:`~torchrl_veronica.envs.BulletTaskEnv`, the evaluation simulator: the
            expert then labels the states the policy reaches across the model gap; the
            re-solves and the policy warm start stay in the model). ``"pybullet"`` uses the
            simulator during training, beyond the paper.

    Examples:
        See ``tests/test_dagger.py``.
    """

    def __init__(
        self,
        task,
        solver,
        *,
        states_per_trajectory: int = 1,
        drop_unconverged=True,
        warm_start: str = "task",
        rollout_noise: float = 0.0,
        rollout_env: str = "model",
    ):
        if int(states_per_trajectory) != states_per_trajectory or states_per_trajectory < 1:
            raise ValueError(
                f"states_per_trajectory must be an integer >= 1, got {states_per_trajectory!r}"
            )
        if warm_start not in WARM_STARTS:
            raise ValueError(f"warm_start must be one of {list(WARM_STARTS)}, got {warm_start!r}")
        if not float(rollout_noise) >= 0.0:
            raise ValueError(f"rollout_noise must be a number >= 0, got {rollout_noise!r}")
        if rollout_env not in ROLLOUT_ENVS:
            raise ValueError(
                f"rollout_env must be one of {list(ROLLOUT_ENVS)}, got {rollout_env!r}"
            )
        self.rollout_env = rollout_env
        self.warm_start = warm_start
        self.rollout_noise = float(rollout_noise)
        self.task = task
        self.solver = solver
        self.states_per_trajectory = int(states_per_trajectory)
        self.drop_unconverged = bool(drop_unconverged)

    def rollout_states(
        self, policy, initial: TensorDict, *, noise: float | None = None
    ) -> torch.Tensor:
        """``[N, T+1, nx]`` states of the policy rolled out in ``rollout_env`` from ``initial``
        (under transition noise of radius ``noise``, by default the relabeler's
        ``rollout_noise``)."""
        noise = self.rollout_noise if noise is None else noise
        return self._rollout(policy, initial, noise, self.rollout_env)[0]

    def continuation(self, policy, x0: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``U [M, T, nu]``: the controls ``policy`` applies over the horizon from the states
        ``x0 [M, nx]`` towards ``goal [M, ng]`` in the noise-free model (the ``"policy"`` warm
        start)."""
        start = TensorDict({keys.STATE: x0, keys.GOAL: goal}, batch_size=[x0.shape[0]])
        return self._rollout(policy, start, 0.0, "model")[1]

    def _rollout(self, policy, initial: TensorDict, noise: float, where: str):
        env = make_rollout_env(self.task, initial.batch_size[0], where)
        if noise > 0:
            from torchrl.envs import TransformedEnv

            from ..envs import TransitionNoise

            env = TransformedEnv(env, TransitionNoise(noise))
        was_training = policy.training
        policy.eval()
        try:
            traj = rollout(env, policy, initial, self.task.horizon)
        finally:
            policy.train(was_training)
            if where == "pybullet":
                env.close()
        states = torch.cat([traj.get(keys.STATE)[:, :1], traj.get(("next", keys.STATE))], dim=1)
        return states, traj.get(keys.ACTION)

    def relabel(
        self,
        policy,
        initial: TensorDict,
        *,
        demo_states: torch.Tensor | None = None,
        demo_actions: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        first_trajectory_id: int = 0,
    ) -> tuple[TensorDict, dict[str, float]]:
        """New demonstrations from the states ``policy`` visits.

        Args:
            policy: ``TensorDictModule`` ``"observation"`` → ``"action"``.
            initial: training initial conditions TensorDict[N] (``"state"``, ``"goal"``).
            demo_states: optional ``[K, nx]`` demonstration states for the covariate-shift
                statistic (distance of visited states to the nearest one, in std units).
            generator: CPU generator of the relabel times.
            first_trajectory_id: ``trajectory_id`` of the first new trajectory.

        Returns:
            ``(demos [M, T], stats)`` with the demonstration keys (``observation``, ``action``,
            ``goal``, ``state``, ``trajectory_id``, ``time_index``, ``cost``) and stats
            ``relabeled`` (M), ``unconverged`` (not converged, or not finite), ``nonfinite``
            (solutions with NaN/Inf, always dropped), ``shift_median``/``shift_p90``
            (covariate shift, when ``demo_states`` is given; ``inf`` for diverged states) and
            ``diverged_visited`` (visited states with a non-finite entry) and, for
            ``warm_start="best"``, ``chosen_task``/``chosen_policy``/``chosen_demonstration``
            (labels per warm start).
        """
        task, T = self.task, self.task.horizon
        if self.warm_start in ("demonstration", "best"):
            want = (initial.batch_size[0], T, task.control_dim)
            if demo_actions is None or tuple(demo_actions.shape) != want:
                got = None if demo_actions is None else tuple(demo_actions.shape)
                raise ValueError(
                    f"warm_start={self.warm_start!r} needs demo_actions of shape {want} (one "
                    f"trajectory per initial condition), got {got}"
                )
        states = self.rollout_states(policy, initial)
        n, k = states.shape[0], self.states_per_trajectory
        times = relabel_times(task, states, k, generator)
        rows = torch.arange(n).unsqueeze(1).expand(n, k)
        x0 = states[rows, times].reshape(n * k, -1)
        goal = initial.get(keys.GOAL).unsqueeze(1).expand(n, k, -1).reshape(n * k, -1)
        stats: dict[str, float] = {}
        if demo_states is not None:
            _, scale = standardization_stats(demo_states)  # the policy's own input units
            visited = states[:, 1:].reshape(-1, states.shape[-1])
            shift = covariate_shift(visited.double(), demo_states.double(), scale)
            stats["shift_median"] = float(shift.median())
            # "higher": a sample, never inf - inf interpolated into NaN
            stats["shift_p90"] = float(torch.quantile(shift, 0.9, interpolation="higher"))
            stats["diverged_visited"] = float((~torch.isfinite(shift)).sum())
        finite = torch.isfinite(x0).all(-1)
        x0, goal = x0[finite], goal[finite]
        s = self.solver
        x0_s = x0.to(dtype=s.dtype, device=s.device)
        x_goal = task.goal_state(goal.to(dtype=s.dtype, device=s.device))
        names = BEST_OF if self.warm_start == "best" else (self.warm_start,)
        sols = []
        for name in names:
            u_init = None
            if name == "policy" and x0.shape[0]:
                u_init = self.continuation(policy, x0, goal)
            elif name == "demonstration":
                u_init = demonstration_continuation(demo_actions, times)[finite.to(times.device)]
            if u_init is not None:
                u_init = u_init.to(dtype=s.dtype, device=s.device)
            sols.append(s.solve(x0_s, u_init=u_init, x_goal=x_goal))
        # a non-finite solution (its warm start's rollout diverged, so DDP returned it as it
        # was) is never a label; it counts as unconverged
        oks = [_finite_solution(sol) for sol in sols]
        if len(sols) == 1:
            sol, ok = sols[0], oks[0]
        else:  # per state, the finite solution of the lowest cost (ties: the first warm start)
            costs = torch.stack(
                [
                    torch.where(ok, sol.get(keys.COST), torch.inf)
                    for sol, ok in zip(sols, oks, strict=True)
                ]
            )
            pick = costs.argmin(0)
            rows = torch.arange(pick.shape[0], device=pick.device)
            sol = torch.stack(sols, 0)[pick, rows]
            ok = torch.stack(oks)[pick, rows]
            for i, name in enumerate(names):
                stats[f"chosen_{name}"] = float(((pick == i) & ok).sum())
        converged = sol.get(keys.CONVERGED) & ok
        keep = converged if self.drop_unconverged else ok
        stats["unconverged"] = float((~converged).sum()) + float((~finite).sum())
        stats["nonfinite"] = float((~ok).sum())
        sol, goal = sol[keep], goal[keep.to(goal.device)]
        stats["relabeled"] = float(sol.batch_size[0])
        demos = trajectory_demonstrations(
            task,
            sol.get(keys.STATE),
            sol.get(keys.ACTION),
            goal,
            sol.get("task_cost", sol.get(keys.COST)),
            first_trajectory_id=first_trajectory_id,
        )
        return demos, stats
