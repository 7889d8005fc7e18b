import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica.collectors import (
    OpenLoopPolicy,
    TrackingPolicy,
    evaluate_policies,
    make_condition_env,
    rollout,
    rollout_metrics,
    solve_baseline,
)
from torchrl_veronica.config import EvaluationConfig, TeacherConfig
from torchrl_veronica.envs import TorchTaskEnv
from torchrl_veronica.tasks import make_task

B = 3


@pytest.fixture(scope="module")
def task():
    return make_task("cartpole_swingup", horizon=15)


@pytest.fixture(scope="module")
def initial(task):
    return task.sample(B, generator=torch.Generator().manual_seed(7))


def _constant_policy(task, value=1.5):
    lin = torch.nn.Linear(task.obs_dim, task.control_dim).to(task.dtype)
    with torch.no_grad():
        lin.weight.zero_()
        lin.bias.fill_(value)
    return TensorDictModule(lin, ["observation"], ["action"])


def _numpy_cost(task, states, actions, goal):
    """Hand-written quadratic cost in float64 numpy (paper eq. TO)."""
    xg = task.goal_state(goal).double().numpy()
    x = states.double().numpy() - xg[:, None]
    u = actions.double().numpy()
    q, r, qf = (m.double().numpy() for m in (task.Q, task.R, task.Qf))
    stage = np.einsum("bti,ij,btj->b", x[:, :-1], q, x[:, :-1])
    stage += np.einsum("bti,ij,btj->b", u, r, u)
    return stage + np.einsum("bi,ij,bj->b", x[:, -1], qf, x[:, -1])


def test_open_loop_replay_matches_model_and_cost(task, initial):
    cfg = EvaluationConfig(num_initial_conditions=B)
    actions = 5.0 * torch.sin(torch.linspace(0, 6, task.horizon)).view(1, -1, 1).expand(B, -1, 1)
    actions = actions.to(task.dtype)
    env = make_condition_env(task, B, "undisturbed", cfg)
    try:
        traj = rollout(env, OpenLoopPolicy(actions), initial, task.horizon)
    finally:
        env.close()
    assert traj.batch_size == torch.Size([B, task.horizon])
    m = rollout_metrics(task, traj)
    torch.testing.assert_close(m["actions"], actions)
    # cost against an independent numpy evaluation of the PyBullet states
    goal = initial["goal"]
    np.testing.assert_allclose(
        m["cost"].numpy(), _numpy_cost(task, m["states"], actions, goal), rtol=1e-4
    )
    # the same open-loop controls through the torch model: PyBullet agrees (model == simulator)
    model = TorchTaskEnv(task, B)
    ref = rollout(model, OpenLoopPolicy(actions), initial, task.horizon)
    torch.testing.assert_close(
        traj["next", "state"][:, -1], ref["next", "state"][:, -1], atol=1e-3, rtol=1e-3
    )


def test_constant_policy_has_zero_variation_and_mismatch_changes_outcome(task, initial):
    cfg = EvaluationConfig(
        num_initial_conditions=B,
        conditions=("undisturbed", "model_mismatch"),
        mass_offset=-0.05,  # half the 0.1 kg pole (-0.25 would leave it without mass)
    )
    policy = _constant_policy(task)
    actions = torch.full((B, task.horizon, 1), 1.5, dtype=task.dtype)
    baseline = TensorDict({"action": actions, "cost": torch.zeros(B)}, [B])
    res = evaluate_policies(task, {"const": policy}, initial, cfg, baseline=baseline)
    und = res["rollouts"]["undisturbed"]["const"]
    mis = res["rollouts"]["model_mismatch"]["const"]
    assert torch.equal(und["total_variation"], torch.zeros(B, dtype=torch.float64))
    assert torch.equal(und["lipschitz"], torch.zeros(B, dtype=torch.float64))
    # the constant policy replays exactly the baseline's open-loop controls
    torch.testing.assert_close(und["cost"], res["baseline"]["cost"])
    assert not torch.allclose(und["cost"], mis["cost"])
    # the baseline under each condition: its open-loop 1.5 N is the constant policy's action
    under = res["baseline_rollouts"]
    assert set(under) == {"undisturbed", "model_mismatch"}
    torch.testing.assert_close(under["undisturbed"]["cost"], res["baseline"]["cost"])
    torch.testing.assert_close(under["model_mismatch"]["cost"], mis["cost"])
    torch.testing.assert_close(under["model_mismatch"]["task_error"], mis["task_error"])
    assert set(res["traces"]) == {"baseline", "const"}
    assert res["traces"]["const"]["action"].shape == (task.horizon, 1)


def test_noise_conditions_same_draws_for_every_variant(task, initial):
    cfg = EvaluationConfig(
        num_initial_conditions=B,
        conditions=("sensor_noise", "transition_noise"),
        sensor_noise_zeta=0.05,
    )
    torch.manual_seed(0)
    lin = torch.nn.Linear(task.obs_dim, task.control_dim).to(task.dtype)
    policy = TensorDictModule(lin, ["observation"], ["action"])
    baseline = TensorDict({"action": torch.zeros(B, task.horizon, 1), "cost": torch.zeros(B)}, [B])
    zero = _constant_policy(task, 0.0)
    policies = {"a": policy, "b": policy, "zero": zero}
    res = evaluate_policies(task, policies, initial, cfg, baseline=baseline)
    for cond in cfg.conditions:
        a, b = res["rollouts"][cond]["a"], res["rollouts"][cond]["b"]
        assert torch.equal(a["cost"], b["cost"])
    # the baseline (zero controls) gets the variants' transition-noise draws: equal to the zero
    # policy's rollout; under sensor noise (its feedback reads the true state) it is not rolled
    z, base = res["rollouts"]["transition_noise"]["zero"], res["baseline_rollouts"]
    torch.testing.assert_close(base["transition_noise"]["cost"], z["cost"])
    assert set(base) == {"transition_noise"}
    assert not torch.allclose(base["transition_noise"]["cost"], res["baseline"]["cost"])
    # sensor noise: what the policy saw is within zeta of the true observation
    env = make_condition_env(task, B, "sensor_noise", cfg)
    try:
        torch.manual_seed(1)
        traj = rollout(env, policy, initial, task.horizon)
    finally:
        env.close()
    true_obs = task.observation(traj["state"], traj["goal"])
    diff = (traj["observation"] - true_obs).abs()
    assert diff.max() <= 0.05 + 1e-6 and diff.max() > 0.01


def test_baseline_solve_and_bad_condition(task, initial):
    out = solve_baseline(task, initial, TeacherConfig(max_iterations=2))
    assert out["action"].shape == (B, task.horizon, 1)
    assert bool((out["action"].abs() <= task.control_high + 1e-6).all())
    with pytest.raises(ValueError, match="condition"):
        make_condition_env(task, B, "windy", EvaluationConfig())
    with pytest.raises(ValueError, match="actions"):
        OpenLoopPolicy(torch.zeros(3, 2))


def test_tracking_policy_is_ddp_local_policy():
    """u_t = clip(U_t + K_t (x_t − X_t)), hand-computed, one time step per call."""
    U = torch.tensor([[[0.5], [-0.2]]])
    X = torch.tensor([[[0.0, 0.0], [1.0, 2.0], [0.0, 0.0]]])
    K = torch.tensor([[[[1.0, -1.0]], [[2.0, 3.0]]]])
    pi = TrackingPolicy(U, X, K, torch.tensor([-1.0]), torch.tensor([1.0]))
    a0 = pi(TensorDict({"state": torch.tensor([[0.25, 0.0]])}, [1]))["action"]
    torch.testing.assert_close(a0, torch.tensor([[0.75]]))
    a1 = pi(TensorDict({"state": torch.tensor([[1.0, 2.5]])}, [1]))["action"]
    torch.testing.assert_close(a1, torch.tensor([[1.0]]))  # -0.2 + 1.5, clipped
    with pytest.raises(ValueError, match="gains"):
        TrackingPolicy(U, X, K[:, :1], torch.tensor([-1.0]), torch.tensor([1.0]))


def test_baseline_tracks_ddp_solution_in_pybullet():
    """kuka3_reach, T = 300: replayed open loop, round-off makes the arm drift away from the
    goal it holds (cm to dm); played with DDP's gains it stays on the solution (< 5 mm)."""
    task = make_task("kuka3_reach")
    init = task.sample(2, generator=torch.Generator().manual_seed(10000))
    sol = solve_baseline(task, init, TeacherConfig(warm_start=True))
    model_err = task.task_error(sol["state"][:, -1], init["goal"])
    assert (model_err < 1e-3).all()
    cfg = EvaluationConfig(num_initial_conditions=2, conditions=("undisturbed",))
    res = evaluate_policies(task, {}, init, cfg, baseline=sol)
    assert (res["baseline"]["task_error"] < 5e-3).all(), res["baseline"]["task_error"]
    open_loop = evaluate_policies(task, {}, init, cfg, baseline=sol.select("action", "cost"))
    assert (open_loop["baseline"]["task_error"] > 1e-2).any()


def test_grasp_traces_set_the_flag_and_match_the_switched_model():
    """Same start without and with the 5 kg object: the policy sees the flag, PyBullet carries
    the payload where it is set, and both runs follow the torch grasp-switched model."""
    from torchrl_veronica.collectors import grasp_traces
    from torchrl_veronica.evaluation import plot_grasp_torques

    task = make_task("kuka_pick_place", horizon=20)
    start = task.sample(1, generator=torch.Generator().manual_seed(3))
    flag = task.bullet.flag_index
    obs_flag = task.obs_dim - 1  # policy input [q, q̇, q_goal, flag]
    lin = torch.nn.Linear(task.obs_dim, task.control_dim).to(task.dtype)
    with torch.no_grad():  # u = 2·flag + 1 N m on every joint (the arm sags under gravity)
        lin.weight.zero_()
        lin.weight[:, obs_flag] = 2.0
        lin.bias.fill_(1.0)
    pol = TensorDictModule(lin, ["observation"], ["action"])
    out = grasp_traces(task, {"none": pol}, start, EvaluationConfig(seed=1))
    free, loaded = out["none"]["free"], out["none"]["loaded"]
    assert torch.all(free["action"] == 1.0) and torch.all(loaded["action"] == 3.0)
    for name, tr, value in (("free", free, 0.0), ("loaded", loaded, 1.0)):
        x = start["state"].clone()
        x[:, flag] = value
        want = [x]
        for t in range(task.horizon):
            x = task.dynamics.step(x, tr["action"][t : t + 1].to(x))
            want.append(x)
        want = torch.cat(want, 0)
        assert torch.all(tr["state"][:, flag] == value), name
        err = (tr["state"].double() - want.double()).abs().max().item()
        assert err < 1e-5, (name, err)
    # the payload changes the motion
    assert (free["state"][-1, :3] - loaded["state"][-1, :3]).abs().max() > 1e-2
    path = plot_grasp_torques(out, Path(tempfile.mkdtemp()) / "grasp.png")
    assert path.stat().st_size > 0
    with pytest.raises(ValueError, match="TensorDict\\[1\\]"):
        grasp_traces(task, {"none": pol}, task.sample(2), EvaluationConfig())


def test_pick_and_place_rollouts_report_the_flag_and_the_wrist_torque_std():
    """Wrist torques alternating ±a_b (a_b = 1, 2, 3, 4 N m) replayed in PyBullet: over the
    last 100 steps their sample std is a_b·√(100/99) (hand-computed), the flag is the start's,
    and the report splits the std by free / loaded starts."""
    from torchrl_veronica.collectors import TAIL_STEPS
    from torchrl_veronica.evaluation import build_report

    task = make_task("kuka_pick_place", horizon=120)
    init = task.sample(4, generator=torch.Generator().manual_seed(0))
    flag = task.bullet.flag_index
    init["state"][:, flag] = torch.tensor([0.0, 1.0, 0.0, 1.0], dtype=init["state"].dtype)
    a = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=task.dtype)
    sign = (-1.0) ** torch.arange(task.horizon, dtype=task.dtype)
    actions = torch.zeros(4, task.horizon, 3, dtype=task.dtype)
    actions[..., 2] = a[:, None] * sign
    env = make_condition_env(task, 4, "undisturbed", EvaluationConfig(num_initial_conditions=4))
    try:
        m = rollout_metrics(task, rollout(env, OpenLoopPolicy(actions), init, task.horizon))
    finally:
        env.close()
    assert TAIL_STEPS == 100
    torch.testing.assert_close(m["grasp"], torch.tensor([0.0, 1.0, 0.0, 1.0], dtype=torch.float64))
    want = a.double() * (100 / 99) ** 0.5
    torch.testing.assert_close(m["wrist_torque_std"], want, rtol=1e-6, atol=0)
    base = {"cost": m["cost"], "task_error": m["task_error"]}
    report = build_report({"baseline": base, "rollouts": {"undisturbed": {"none": m}}})
    entry = report["results"]["undisturbed"]["none"]
    assert entry["wrist_torque_std_free"]["max"] == pytest.approx(float(want[2]))
    assert entry["wrist_torque_std_loaded"]["median"] == pytest.approx(float(want[[1, 3]].mean()))
