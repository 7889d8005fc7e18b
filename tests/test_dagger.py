"""DAgger relabelling: visited states vs a hand rollout, labels vs an independent solve."""

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_veronica.config import TeacherConfig
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import make_solver
from torchrl_veronica.training.dagger import DaggerRelabeler, covariate_shift


class _Zero(torch.nn.Module):
    def __init__(self, nu):
        super().__init__()
        self.nu = nu
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def forward(self, obs):
        return obs.new_zeros(*obs.shape[:-1], self.nu) + 0.0 * self.dummy


def _swingup(n: int, seed: int, max_iterations: int = 3):
    """The cart-pole swing-up (T = 12), its control-regularized solver settings, ``n`` starts and
    the zero policy: the set-up shared by the warm-start tests."""
    task = make_task("cartpole_swingup", horizon=12)
    cfg = TeacherConfig(
        max_iterations=max_iterations, warm_start=True, regularization="control", mu_init=1e-2
    )
    init = task.sample(n, generator=torch.Generator().manual_seed(seed))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    return task, cfg, init, policy


def test_covariate_shift_matches_brute_force():
    rng = np.random.default_rng(0)
    v, d, s = rng.standard_normal((7, 3)), rng.standard_normal((11, 3)), np.array([1.0, 2.0, 0.5])
    ref = np.sqrt((((v[:, None] - d[None]) / s) ** 2).sum(-1)).min(1)
    got = covariate_shift(torch.from_numpy(v), torch.from_numpy(d), torch.from_numpy(s))
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-10)


def test_covariate_shift_of_a_diverged_state_is_infinite_not_nan():
    # session 10: one diverged kuka7 rollout made the logged median NaN
    d = torch.zeros(4, 2, dtype=torch.float64)
    v = torch.tensor([[3.0, 4.0], [float("nan"), 0.0], [float("inf"), 1.0], [0.0, 1.0]])
    got = covariate_shift(v.double(), d, torch.ones(2, dtype=torch.float64))
    assert got.tolist() == [5.0, float("inf"), float("inf"), 1.0]
    assert float(got.median()) == 5.0  # a number while fewer than half diverged


def test_relabel_solves_from_the_states_the_policy_visits():
    task = make_task("cartpole_swingup", horizon=12)
    cfg = TeacherConfig(max_iterations=30, warm_start=True, regularization="control", mu_init=1e-2)
    init = task.sample(3, generator=torch.Generator().manual_seed(0))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    relabeler = DaggerRelabeler(task, make_solver(task, cfg), states_per_trajectory=2,
                                drop_unconverged=False)  # fmt: skip
    # the passive rollout (zero force) by hand
    x, states = init["state"], [init["state"]]
    for _ in range(task.horizon):
        x = task.dynamics.step(x, torch.zeros(3, 1, dtype=x.dtype))
        states.append(x)
    states = torch.stack(states, 1)
    torch.testing.assert_close(relabeler.rollout_states(policy, init), states)
    demos, stats = relabeler.relabel(
        policy, init, demo_states=states[:, :1].reshape(3, 4),
        generator=torch.Generator().manual_seed(5), first_trajectory_id=10,
    )  # fmt: skip
    times = torch.randint(1, task.horizon, (3, 2), generator=torch.Generator().manual_seed(5))
    x0 = states[torch.arange(3).unsqueeze(1).expand(3, 2), times].reshape(6, 4)
    assert tuple(demos.batch_size) == (6, task.horizon) and stats["relabeled"] == 6
    torch.testing.assert_close(demos["state"][:, 0], x0.to(demos["state"].dtype))
    ref = make_solver(task, cfg).solve(x0, x_goal=task.goal_state(init["goal"][:1].expand(6, 0)))
    torch.testing.assert_close(demos["action"], ref["action"].to(demos["action"].dtype))
    assert demos["trajectory_id"][:, 0].tolist() == list(range(10, 16))
    assert stats["shift_median"] > 0


def test_relabel_drops_unconverged_solutions():
    task = make_task("cartpole_swingup", horizon=12)
    cfg = TeacherConfig(max_iterations=1, warm_start=False)  # one iteration: none converges
    init = task.sample(2, generator=torch.Generator().manual_seed(0))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    demos, stats = DaggerRelabeler(task, make_solver(task, cfg)).relabel(policy, init)
    assert demos.batch_size[0] == stats["relabeled"] == 2 - stats["unconverged"]
    assert stats["unconverged"] >= 1


def test_policy_warm_start_solves_from_the_policys_continuation():
    """``warm_start="policy"``: each relabel solve starts from the controls the policy applies
    from that state (zero force for the zero policy), not the task's energy-pumping guess;
    reference: the solver called by hand with ``u_init = 0``."""
    task, cfg, init, policy = _swingup(2, 1)
    kw = dict(states_per_trajectory=1, drop_unconverged=False)
    ours = DaggerRelabeler(task, make_solver(task, cfg), warm_start="policy", **kw)
    x0_of = DaggerRelabeler(task, make_solver(task, cfg), **kw)
    states = x0_of.rollout_states(policy, init)
    times = torch.randint(1, task.horizon, (2, 1), generator=torch.Generator().manual_seed(3))
    x0 = states[torch.arange(2).unsqueeze(1), times].reshape(2, 4)
    goal = init["goal"]
    torch.testing.assert_close(ours.continuation(policy, x0, goal), torch.zeros(2, 12, 1).to(x0))
    demos, _ = ours.relabel(policy, init, generator=torch.Generator().manual_seed(3))
    solver = make_solver(task, cfg)
    ref = solver.solve(x0, u_init=torch.zeros(2, 12, 1).to(x0), x_goal=task.goal_state(goal))
    torch.testing.assert_close(demos["action"], ref["action"].to(demos["action"].dtype))
    task_ws, _ = x0_of.relabel(policy, init, generator=torch.Generator().manual_seed(3))
    assert (task_ws["action"] - demos["action"]).abs().max() > 1e-3  # the warm start mattered


def test_rollout_noise_moves_each_transition_within_its_radius():
    """``rollout_noise = ζ``: every visited transition is the model's step plus a nonzero
    perturbation of at most ζ per entry (ℓ∞), the noise-free rollout exactly the model's."""
    task = make_task("cartpole_swingup", horizon=8)
    cfg = TeacherConfig(max_iterations=1)
    init = task.sample(3, generator=torch.Generator().manual_seed(0))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    relabeler = DaggerRelabeler(task, make_solver(task, cfg), rollout_noise=0.01)
    torch.manual_seed(0)
    states = relabeler.rollout_states(policy, init)
    clean = task.dynamics.step(states[:, :-1].reshape(-1, 4), torch.zeros(24, 1).to(states))
    jump = (states[:, 1:].reshape(-1, 4) - clean).abs()
    assert float(jump.max()) <= 0.01 + 1e-12 and float(jump.amax(-1).min()) > 0
    plain = relabeler.rollout_states(policy, init, noise=0.0)
    step = task.dynamics.step(plain[:, :-1].reshape(-1, 4), torch.zeros(24, 1).to(plain))
    torch.testing.assert_close(plain[:, 1:].reshape(-1, 4), step)
    with pytest.raises(ValueError, match="warm_start must be one of"):
        DaggerRelabeler(task, make_solver(task, cfg), warm_start="expert")
    with pytest.raises(ValueError, match="rollout_noise must be a number >= 0, got -1"):
        DaggerRelabeler(task, make_solver(task, cfg), rollout_noise=-1)


def test_non_finite_solutions_are_never_labels():
    """A solution with NaN states (its warm start diverged, DDP returned it as rolled out) is
    dropped even with ``drop_unconverged=False``; the finite ones are kept as solved."""
    task = make_task("cartpole_swingup", horizon=6)
    init = task.sample(3, generator=torch.Generator().manual_seed(0))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    real = make_solver(task, TeacherConfig(max_iterations=2))

    class _Diverging:
        dtype, device = real.dtype, real.device

        def solve(self, x0, **kw):
            sol = real.solve(x0, **kw)
            sol["state"][0, 3:] = float("nan")
            sol["converged"][:] = False
            self.sol = sol
            return sol

    solver = _Diverging()
    relabeler = DaggerRelabeler(task, solver, drop_unconverged=False)
    demos, stats = relabeler.relabel(policy, init, generator=torch.Generator().manual_seed(0))
    assert stats["nonfinite"] == 1 and stats["relabeled"] == 2 and stats["unconverged"] == 3
    assert torch.isfinite(demos["observation"]).all()
    torch.testing.assert_close(demos["action"], solver.sol["action"][1:].to(demos["action"]))


def test_demonstration_warm_start_continues_the_demonstration():
    """``warm_start="demonstration"``: each relabel solve starts from the rest of the
    demonstration of its initial condition (``U_t … U_{T−1}``, then ``U_{T−1}`` repeated);
    reference: the continuation built by hand and the solver called with it. Missing or
    misshaped ``demo_actions`` are refused."""
    from torchrl_veronica.training.dagger import demonstration_continuation

    task, cfg, init, policy = _swingup(2, 1)
    kw = dict(states_per_trajectory=2, drop_unconverged=False)
    ours = DaggerRelabeler(task, make_solver(task, cfg), warm_start="demonstration", **kw)
    demo_u = torch.linspace(-5, 5, 2 * 12).reshape(2, 12, 1).to(task.dtype)
    times = torch.randint(1, task.horizon, (2, 2), generator=torch.Generator().manual_seed(3))
    hand = torch.stack(
        [
            torch.cat([demo_u[i, t:], demo_u[i, -1:].expand(t, 1)])
            for i in range(2)
            for t in times[i].tolist()
        ]
    )
    torch.testing.assert_close(demonstration_continuation(demo_u, times), hand, rtol=0, atol=0)
    demos, _ = ours.relabel(
        policy, init, demo_actions=demo_u, generator=torch.Generator().manual_seed(3)
    )
    states = ours.rollout_states(policy, init)
    x0 = states[torch.arange(2).unsqueeze(1).expand(2, 2), times].reshape(4, 4)
    goal = init["goal"].unsqueeze(1).expand(2, 2, 0).reshape(4, 0)
    ref = make_solver(task, cfg).solve(x0, u_init=hand.to(x0), x_goal=task.goal_state(goal))
    torch.testing.assert_close(demos["action"], ref["action"].to(demos["action"].dtype))
    with pytest.raises(ValueError, match=r"demo_actions of shape \(2, 12, 1\).*got None"):
        ours.relabel(policy, init)
    with pytest.raises(ValueError, match=r"got \(2, 11, 1\)"):
        ours.relabel(policy, init, demo_actions=demo_u[:, :11])


def test_pybullet_rollouts_visit_the_simulators_states():
    """``rollout_env="pybullet"``: the visited states are those of the policy rolled out in
    ``BulletTaskEnv`` (reference: the same rollout by hand), which differ from the model's;
    the relabel solves start from them. An unknown env is refused."""
    from torchrl_veronica.collectors import rollout
    from torchrl_veronica.envs import BulletTaskEnv

    task, cfg, init, policy = _swingup(3, 2)
    kw = dict(states_per_trajectory=1, drop_unconverged=False)
    ours = DaggerRelabeler(task, make_solver(task, cfg), rollout_env="pybullet", **kw)
    env = BulletTaskEnv(task, 3, dtype=task.dtype)
    traj = rollout(env, policy, init, task.horizon)
    env.close()
    want = torch.cat([traj["state"][:, :1], traj["next", "state"]], 1)
    got = ours.rollout_states(policy, init)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    model = DaggerRelabeler(task, make_solver(task, cfg), **kw).rollout_states(policy, init)
    assert (got - model).abs().max() > 0  # the simulator is not the model
    demos, _ = ours.relabel(policy, init, generator=torch.Generator().manual_seed(4))
    times = torch.randint(1, task.horizon, (3, 1), generator=torch.Generator().manual_seed(4))
    x0 = want[torch.arange(3).unsqueeze(1), times].reshape(3, 4)
    torch.testing.assert_close(demos["state"][:, 0], x0.to(demos["state"].dtype))
    with pytest.raises(ValueError, match=r"rollout_env must be one of \['model', 'pybullet'\]"):
        DaggerRelabeler(task, make_solver(task, cfg), rollout_env="mujoco")


def test_best_warm_start_keeps_the_cheapest_of_three_solves():
    """``warm_start="best"``: the task, policy and demonstration warm starts are each solved
    and, per state, the lowest-cost solution is the label; reference: the three solves by
    hand and their per-state argmin. The choice counts are reported."""
    from torchrl_veronica.training.dagger import demonstration_continuation

    task = make_task("cartpole_swingup", horizon=12)
    T = task.horizon
    cfg = TeacherConfig(max_iterations=2, warm_start=True, regularization="control", mu_init=1e-2)
    init = task.sample(4, generator=torch.Generator().manual_seed(6))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    kw = dict(states_per_trajectory=1, drop_unconverged=False)
    ours = DaggerRelabeler(task, make_solver(task, cfg), warm_start="best", **kw)
    times = torch.randint(1, T, (4, 1), generator=torch.Generator().manual_seed(8))
    x0 = ours.rollout_states(policy, init)[torch.arange(4).unsqueeze(1), times].reshape(4, 4)
    goal = task.goal_state(init["goal"])
    long = TeacherConfig(max_iterations=60, warm_start=True)
    plan = make_solver(task, long).solve(x0, x_goal=goal)["action"]
    demo_u = torch.zeros(4, T, 1, dtype=task.dtype)
    for i in range(2):
        t = int(times[i, 0])
        demo_u[i, t:] = plan[i, : T - t]
    demos, stats = ours.relabel(
        policy, init, demo_actions=demo_u, generator=torch.Generator().manual_seed(8)
    )
    starts = [None, torch.zeros(4, T, 1).to(x0), demonstration_continuation(demo_u, times)]
    refs = [make_solver(task, cfg).solve(x0, u_init=u, x_goal=goal) for u in starts]
    pick = torch.stack([r["cost"] for r in refs]).argmin(0)
    want = torch.stack([refs[int(p)]["action"][i] for i, p in enumerate(pick)])
    torch.testing.assert_close(demos["action"], want.to(demos["action"].dtype))
    assert sum(stats[f"chosen_{n}"] for n in ("task", "policy", "demonstration")) == 4
    assert stats["chosen_demonstration"] == float((pick == 2).sum())


def test_best_warm_start_picks_per_state_and_never_a_non_finite_solution():
    """The selection of ``warm_start="best"`` with scripted costs (a stub solver: the n-th call
    is the n-th warm start): per state the lowest finite cost wins, a NaN solution never."""
    task = make_task("cartpole_swingup", horizon=6)
    init = task.sample(4, generator=torch.Generator().manual_seed(0))
    policy = TensorDictModule(_Zero(1).to(task.dtype), ["observation"], ["action"])
    real = make_solver(task, TeacherConfig(max_iterations=1))
    costs = [[1.0, 5.0, 3.0, 0.1], [2.0, 1.0, 4.0, 9.0], [3.0, 6.0, 0.5, 0.2]]  # task/policy/demo

    class _Scripted:
        dtype, device = real.dtype, real.device

        def __init__(self):
            self.calls = []

        def solve(self, x0, **kw):
            sol = real.solve(x0, **kw)
            n = len(self.calls)
            sol["cost"] = torch.tensor(costs[n], dtype=sol["cost"].dtype)
            sol["action"][:] = float(n)  # which warm start it came from
            if n != 1:
                sol["state"][3, 2:] = float("nan")  # state 3: only the policy's is finite
            self.calls.append(kw.get("u_init"))
            return sol

    solver = _Scripted()
    relabeler = DaggerRelabeler(task, solver, drop_unconverged=False, warm_start="best")
    demo_u = torch.zeros(4, task.horizon, 1, dtype=task.dtype)
    demos, stats = relabeler.relabel(
        policy, init, demo_actions=demo_u, generator=torch.Generator().manual_seed(0)
    )
    assert len(solver.calls) == 3 and solver.calls[0] is None  # task, policy, demonstration
    assert demos["action"][:, 0, 0].tolist() == [0.0, 1.0, 2.0, 1.0]
    assert (stats["chosen_task"], stats["chosen_policy"], stats["chosen_demonstration"]) == (
        1.0,
        2.0,
        1.0,
    )
    assert stats["nonfinite"] == 0 and stats["relabeled"] == 4


def test_relabel_times_stop_where_the_rollout_falls():
    """For a task with an ``upright`` test the relabel times lie in ``[1, t_fall)`` (by hand:
    rows falling at t = 4, never, and at t = 1); without one they are ``randint(1, T)``."""
    from torchrl_veronica.training.dagger import relabel_times

    class _Upright:
        def upright(self, state):
            return state[..., 0] > 0

    T = 8
    states = torch.ones(3, T + 1, 2)
    states[0, 4:, 0] = -1.0  # not upright from t = 4
    states[2, 1:, 0] = -1.0  # fallen at once
    t = relabel_times(_Upright(), states, 200, torch.Generator().manual_seed(0))
    assert t.shape == (3, 200)
    assert set(t[0].tolist()) == {1, 2, 3}
    assert set(t[1].tolist()) == set(range(1, T))
    assert set(t[2].tolist()) == {1}
    plain = relabel_times(object(), states, 5, torch.Generator().manual_seed(3))
    torch.testing.assert_close(
        plain, torch.randint(1, T, (3, 5), generator=torch.Generator().manual_seed(3))
    )


def _linear_quadratic_task(horizon: int):
    """The task protocol around two double integrators (x = [p1, p2, v1, v2], u = [a1, a2],
    ``tests/teacher/teacher_linear_system.py``): linear dynamics, a quadratic cost towards the
    origin, no control limits, so the expert's optimum is finite-horizon LQR."""
    import importlib.util
    from pathlib import Path

    from torchrl_veronica.tasks.task import Task

    path = Path(__file__).parent / "teacher" / "teacher_linear_system.py"
    spec = importlib.util.spec_from_file_location("teacher_linear_system", path)
    linear = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(linear)

    class LQTask(Task):
        def _sample(self, n, generator):
            x = 2.0 * torch.rand(n, 4, generator=generator, dtype=torch.float64) - 1.0
            return x, torch.zeros(n, 0, dtype=torch.float64)

        def goal_state(self, goal):
            return goal.new_zeros(*goal.shape[:-1], 4)

        def task_error(self, state, goal):
            return state.norm(dim=-1)

    q = torch.tensor([1.0, 2.0, 0.1, 0.2], dtype=torch.float64)
    r = torch.tensor([0.5, 0.3], dtype=torch.float64)
    return LQTask("lq", linear.double_integrator(), horizon, torch.diag(q), torch.diag(r),
                  10.0 * torch.diag(q), 0, bullet=None)  # fmt: skip


def _riccati_controls(A, B, Q, R, Qf, x0, horizon):
    """Finite-horizon discrete LQR from each row of ``x0`` (numpy, float64): ``[M, T, nu]``."""
    P, gains = Qf, []
    for _ in range(horizon):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A - A.T @ P @ B @ K
        gains.append(K)
    x, us = x0, []
    for K in gains[::-1]:
        us.append(-x @ K.T)
        x = x @ A.T + us[-1] @ B.T
    return np.stack(us, 1)


def test_relabels_are_the_lqr_controls_from_states_on_the_policys_rollout():
    """On a linear-quadratic task every relabel is the Riccati LQR solution from its start
    (the expert's exact optimum, computed independently of box-DDP), and every start is a state
    of the closed-loop rollout ``x' = (A + B K) x`` of the linear policy ``u = K x``, computed by
    hand, at a time in [1, T)."""
    task = _linear_quadratic_task(horizon=8)
    K = torch.tensor([[-1.0, 0.0, -0.5, 0.0], [0.0, -0.3, 0.0, -0.2]], dtype=torch.float64)
    linear = torch.nn.Linear(4, 2, bias=False, dtype=torch.float64)
    linear.weight.data.copy_(K)
    policy = TensorDictModule(linear, ["observation"], ["action"])
    solver = make_solver(task, TeacherConfig(max_iterations=5, mu_init=0.0))
    relabeler = DaggerRelabeler(task, solver, states_per_trajectory=3)
    init = task.sample(5, generator=torch.Generator().manual_seed(2))
    demos, stats = relabeler.relabel(policy, init, generator=torch.Generator().manual_seed(7))
    assert stats["relabeled"] == 15 and stats["unconverged"] == 0
    A, B = task.dynamics.A.numpy(), task.dynamics.B.numpy()
    x, visited = init["state"].numpy(), []
    for _ in range(task.horizon):
        x = x @ (A + B @ K.numpy()).T
        visited.append(x)
    visited = np.stack(visited[:-1], 1)  # [N, T-1, nx]: times 1 .. T-1
    # (the demonstrations are stored in torch's default dtype, float32: compare in it)
    x0 = demos["state"][:, 0].numpy()
    hit = (visited.astype(np.float32)[None] == x0[:, None, None]).all(-1)  # [M, N, T-1]
    assert (hit.reshape(15, -1).sum(1) == 1).all()  # every start is one visited state
    rows = np.array([np.argwhere(h)[0, 0] for h in hit])  # the rollout of each start
    assert sorted(rows.tolist()) == sorted([0, 1, 2, 3, 4] * 3)  # three from each rollout
    start = np.stack([visited[tuple(np.argwhere(h)[0])] for h in hit])  # in float64
    Q, R, Qf = (w.double().numpy() for w in (task.Q, task.R, task.Qf))
    want = _riccati_controls(A, B, Q, R, Qf, start, task.horizon)
    got = demos["action"].double().numpy()
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)  # float32 round-off
    assert np.abs(want).max() > 0.1  # real controls, not the zero guess
    # and the labels' states are the rollout of those controls from the start
    xs = [start]
    for t in range(task.horizon - 1):
        xs.append(xs[-1] @ A.T + want[:, t] @ B.T)
    np.testing.assert_allclose(demos["state"].double().numpy(), np.stack(xs, 1), rtol=1e-6,
                               atol=1e-7)  # fmt: skip


def test_fresh_relabel_starts_are_new_draws_of_the_task_distribution():
    """`relabel_initial_conditions`: "training" returns the training starts themselves; "fresh"
    as many new ones, exactly `task.sample` with the given generator (an independent draw)."""
    from torchrl_veronica.training import relabel_initial_conditions

    task = make_task("cartpole_swingup", horizon=12)
    train = task.sample(6, generator=torch.Generator().manual_seed(0))
    assert relabel_initial_conditions(task, train, "training") is train
    fresh = relabel_initial_conditions(task, train, "fresh", torch.Generator().manual_seed(5))
    want = task.sample(6, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(fresh["state"], want["state"], rtol=0, atol=0)
    assert fresh.batch_size == train.batch_size
    assert not torch.isclose(fresh["state"], train["state"]).all(-1).any()
    low, high = task.init_low.to(fresh["state"]), task.init_high.to(fresh["state"])
    assert ((fresh["state"] >= low) & (fresh["state"] <= high)).all()
    with pytest.raises(ValueError, match=r"one of \['training', 'fresh'\], got 'new'"):
        relabel_initial_conditions(task, train, "new")


@pytest.mark.slow  # three tiny pipeline runs (6 s): CI (VERONICA_SLOW=1)
def test_chain_relabels_from_fresh_starts_per_iteration(tmp_path, monkeypatch):
    """With `admm.relabel_starts=fresh` the chain's DAgger rollouts start from one new draw per
    ADMM iteration (`derive_seed(seed, iteration, "relabel_starts")`), the same for every
    variant and never the training starts; the default keeps the training starts."""
    from tiny_recipe import TINY_RUN

    from torchrl_veronica.pipeline import run_recipe
    from torchrl_veronica.training import derive_seed

    seen = []
    original = DaggerRelabeler.relabel

    def spy(self, policy, initial, **kw):
        seen.append((initial["state"].clone(), kw["demo_actions"]))
        return original(self, policy, initial, **kw)

    monkeypatch.setattr(DaggerRelabeler, "relabel", spy)
    recipe = "recipes/quick.yaml"
    over = [o for o in TINY_RUN if not o.startswith(("loss.variants", "evaluation.conditions"))]
    over += ["loss.variants=[none, stackelberg]", "evaluation.conditions=[undisturbed]"]
    over += ["admm.relabel_states=1", "admm.max_iterations=3", "admm.patience=3"]
    run_recipe(recipe, run_dir=tmp_path / "fresh", overrides=[*over, "admm.relabel_starts=fresh"],
               progress=False)  # fmt: skip
    from torchrl_veronica._utils import load_checkpoint

    train = load_checkpoint(tmp_path / "fresh" / "checkpoints" / "initial.pt")["initial"]["state"]
    task = make_task("kuka3_reach", horizon=15)
    n = seen[0][0].shape[0]
    for p in (1, 2):
        want = task.sample(
            n, generator=torch.Generator().manual_seed(derive_seed(0, p, "relabel_starts"))
        )["state"]
        got = [s for s, _ in seen if torch.equal(s.to(want), want)]
        assert len(got) == 2, f"iteration {p}: both variants from its fresh draw"
    assert len(seen) == 4 and all(a is None for _, a in seen)
    assert not any(torch.equal(s.to(train), train) for s, _ in seen)
    seen.clear()
    run_recipe(recipe, run_dir=tmp_path / "train", overrides=[*over, "loss.variants=[none]"],
               progress=False)  # fmt: skip
    assert len(seen) == 2 and torch.equal(seen[0][0], seen[1][0])
    assert all(a is not None for _, a in seen)
