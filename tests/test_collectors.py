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
    cfg = EvaluationConfig(num_initial_conditions=B, conditions=("undisturbed", "model_mismatch"))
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
    assert set(res["traces"]) == {"baseline", "const"}
    assert res["traces"]["const"]["action"].shape == (task.horizon, 1)


def test_noise_conditions_same_draws_for_every_variant(task, initial):
    pytest.importorskip("torchrl_veronica.envs", reason="envs")
    from torchrl_veronica import envs

    if not hasattr(envs, "SensorNoise"):
        pytest.skip("SensorNoise not available yet")
    cfg = EvaluationConfig(
        num_initial_conditions=B,
        conditions=("sensor_noise", "transition_noise"),
        sensor_noise_zeta=0.05,
    )
    torch.manual_seed(0)
    lin = torch.nn.Linear(task.obs_dim, task.control_dim).to(task.dtype)
    policy = TensorDictModule(lin, ["observation"], ["action"])
    baseline = TensorDict({"action": torch.zeros(B, task.horizon, 1), "cost": torch.zeros(B)}, [B])
    res = evaluate_policies(task, {"a": policy, "b": policy}, initial, cfg, baseline=baseline)
    for cond in cfg.conditions:
        a, b = res["rollouts"][cond]["a"], res["rollouts"][cond]["b"]
        assert torch.equal(a["cost"], b["cost"])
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
