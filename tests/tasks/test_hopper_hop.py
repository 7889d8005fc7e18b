"""hopper_hop: sampler, costs and task error by hand, both envs (specs, PyBullet with the ground
plane and the sub-steps against the model, mass mismatch, noise transforms), the upright metric
by hand, and the DDP from the designed hop (it leaves the ground)."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_veronica.envs import (
    MIN_LINK_MASS,
    BulletTaskEnv,
    SensorNoise,
    TorchTaskEnv,
    TransitionNoise,
)
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


@pytest.fixture(scope="module")
def task():
    t = make_task("hopper_hop")
    t.dynamics.double()
    return t


def test_sampler_stands_inside_documented_boxes(task):
    init = task.sample(300, generator=torch.Generator().manual_seed(0))
    x, goal = init["state"].double(), init["goal"].double()
    rest = task.rest_state
    assert (x[:, 3:5] - rest[3:5]).abs().max() <= 0.05 + 1e-9
    assert (x[:, 2] - rest[2]).abs().max() <= 0.03 + 1e-9
    assert x[:, 0].abs().max() <= 0.02 + 1e-9 and x[:, 5:].abs().max() <= 0.05 + 1e-9
    d = goal[:, 0] - x[:, 0]
    assert d.min() >= 0.15 - 1e-9 and d.max() <= 0.35 + 1e-9 and d.max() - d.min() > 0.15
    # standing on the lower of heel and toe at the rest penetration (about -1.4 mm)
    gaps = task.dynamics.contact_gaps(x)
    rest_gap = task.dynamics.contact_gaps(rest).min()
    torch.testing.assert_close(gaps.min(-1).values, rest_gap.expand(300), atol=1e-9, rtol=0)
    assert bool(task.upright(x).all())
    again = task.sample(300, generator=torch.Generator().manual_seed(0))
    assert torch.equal(again["state"], init["state"])


def test_costs_task_error_and_upright_by_hand(task):
    x = task.rest_state.clone().unsqueeze(0)
    x[0, 0] = 0.1
    x[0, 2] += 0.2
    x[0, 6] = -1.0
    goal = torch.tensor([[0.3]], dtype=torch.float64)
    u = torch.tensor([[2.0, -3.0]], dtype=torch.float64)
    # x̂ = (-0.2, 0, 0.2, 0, 0, 0, -1, 0, 0, 0): Q = (2, 1, 5, ..., ż: 0.01, ...), R = 1e-2
    want = 2 * 0.04 + 5 * 0.04 + 0.01 * 1.0 + 1e-2 * 13
    assert float(task.stage_cost(x, u, goal)) == pytest.approx(want, rel=1e-6)  # float32 Q
    assert float(task.terminal_cost(x, goal)) == pytest.approx(
        500 * 0.04 + 200 * 0.04 + 10 * 1.0, rel=1e-6
    )
    assert float(task.task_error(x, goal)) == pytest.approx(0.2)
    fallen = x.clone()
    fallen[0, 2] = 1.2
    low = x.clone()
    low[0, 1] = 0.3
    assert task.upright(x).tolist() == [True]
    assert task.upright(fallen).tolist() == [False] and task.upright(low).tolist() == [False]
    # reached: upright and |x − x*| <= 0.05 m (x is 0.2 m short of the target here)
    near = x.expand(4, 10).clone()
    near[:, 0] = torch.tensor([0.3, 0.25, 0.249, 0.36])  # errors 0, 0.05, 0.051, 0.06
    assert task.reached(near, goal).tolist() == [True, True, False, False]
    assert task.reached(x, goal).tolist() == [False]  # standing, but where it started
    fallen[0, 0] = 0.3
    assert task.reached(fallen, goal).tolist() == [False]  # at the target, lying down
    with pytest.raises(ValueError, match="last dim 1"):
        task.goal_state(torch.zeros(2, 3))


@pytest.mark.parametrize("env_cls", [TorchTaskEnv, BulletTaskEnv])
def test_check_env_specs(task, env_cls):
    env = env_cls(task, 3, seed=0)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["observation"].shape == (3, 11)
    env.close()


def test_bullet_env_flight_equals_model_and_ground_carries_the_weight(task):
    """In the air the PyBullet env (4 sub-steps per step) equals the model to 1e-10; standing
    at rest with the holding torques, its plane carries the hopper (the base stays within 3 mm
    of the model's rest height over 0.1 s)."""
    n = 2
    init = task.sample(n, generator=torch.Generator().manual_seed(5))
    init["state"][:, 1] += 0.8  # high in the air
    env = BulletTaskEnv(task, n)
    td = env.reset(init.clone())
    x = init["state"]
    g = torch.Generator().manual_seed(6)
    err = 0.0
    for _ in range(10):
        u = 5.0 * torch.randn(n, 2, generator=g, dtype=torch.float64)
        td["action"] = u
        td = env.step(td)
        x = task.dynamics.step(x, u)
        err = max(err, float((td["next", "state"] - x).abs().max()))
        td = step_mdp(td)
    assert err < 1e-10
    rest = init.clone()
    rest["state"] = task.rest_state.expand(n, 10).clone()
    td = env.reset(rest)
    for _ in range(10):
        td["action"] = task.rest_controls.expand(n, 2).clone()
        td = step_mdp(env.step(td))
    assert (td["state"][:, 1] - task.rest_state[1]).abs().max() < 3e-3
    env.close()


def test_mass_mismatch_and_noise_transforms(task):
    # hopper.urdf: torso 3, thigh 1, shank 0.6, foot 0.2 kg: -0.25 kg would leave the foot
    # at -0.05 kg, refused unless floored explicitly (recipes/hopper.yaml: mass_floor 0.001)
    with pytest.raises(ValueError, match=r"'foot' \(0.2 kg -> -0.05 kg\).*> -0.2 kg"):
        BulletTaskEnv(task, 2, mass_offset=-0.25, seed=0)
    light = BulletTaskEnv(task, 2, mass_offset=-0.25, mass_floor=MIN_LINK_MASS, seed=0)
    masses = light.link_masses()
    # world, sliders, heel and toe are massless; torso, thigh, shank 0.25 kg lighter, the
    # 0.2 kg foot floored at MIN_LINK_MASS
    assert masses == pytest.approx([0, 0, 0, 2.75, 0.75, 0.35, MIN_LINK_MASS, 0, 0])
    init = task.sample(2, generator=torch.Generator().manual_seed(1))
    env = TransformedEnv(light, SensorNoise(0.01, seed=0))
    td = env.reset(init.clone())
    measured = td["observation"][:, :10]
    assert 0 < float((measured - td["state"]).abs().max()) <= 0.01 + 1e-12
    assert torch.equal(td["observation"][:, 10], init["goal"][:, 0])  # the goal is not noised
    env.close()
    tenv = TransformedEnv(TorchTaskEnv(task, 2, seed=0), TransitionNoise(0.01, seed=0))
    out = tenv.rollout(3)
    assert out["next", "state"].shape == (2, 3, 10)
    tenv.close()


@pytest.mark.slow  # 7-10 s: CI (VERONICA_SLOW=1); the README suite stays under 2 min
def test_ddp_from_the_designed_hop_lowers_the_cost_and_flies(task):
    """Box-DDP from the designed hop (float64, 2 problems, 8 iterations) lowers the task cost
    and its solution leaves the ground (both contacts > 5 mm up) for several steps, landing
    upright within 5 cm of the target. Measured: costs 0.17 and 0.23 of the warm start's, 13
    and 20 steps in the air, 4.6 and 2.6 cm from the target (20 iterations: 4.5 and 4.5 cm)."""
    init = task.sample(2, generator=torch.Generator().manual_seed(0))
    goal = task.goal_state(init["goal"])
    u0 = task.initial_actions(init["state"], goal)
    cost0 = torch.zeros(2, dtype=torch.float64)
    x = init["state"]
    for t in range(task.horizon):
        cost0 += task.stage_cost(x, u0[:, t], init["goal"])
        x = task.dynamics.step(x, u0[:, t])
    cost0 += task.terminal_cost(x, init["goal"])
    ddp = BoxDDP(
        task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), task.horizon, max_iterations=8
    )
    sol = ddp.solve(init["state"], u_init=u0, x_goal=goal)
    assert bool((sol["cost"] < 0.5 * cost0).all())
    air = (task.dynamics.contact_gaps(sol["state"]) > 0.005).all(-1)
    assert bool((air.sum(1) >= 5).all())
    final = sol["state"][:, -1]
    assert bool(task.upright(final).all())
    assert bool((task.task_error(final, init["goal"]) < 0.05).all())


def test_open_loop_baseline_upright_metric_and_rollout_plot(task, tmp_path):
    """``evaluation.baseline = "open_loop"`` replays the TO controls without their feedback
    gains (huge gains here would change them), rollouts report ``upright``, the report has its
    table and the plots the rollout figure (base height, contact phases)."""
    from tensordict import TensorDict

    from torchrl_veronica.collectors import evaluate_policies
    from torchrl_veronica.config import EvaluationConfig, load_config
    from torchrl_veronica.evaluation import build_report, make_plots, render_markdown

    n, T = 2, task.horizon
    init = task.sample(n, generator=torch.Generator().manual_seed(3))
    actions = task.initial_actions(init["state"])
    baseline = TensorDict(
        {
            "action": actions,
            "state": torch.zeros(n, T + 1, 10, dtype=torch.float64),
            "feedback_gain": torch.full((n, T, 2, 10), 1e3, dtype=torch.float64),
            "cost": torch.ones(n, dtype=torch.float64),
        },
        batch_size=[n],
    )

    class Hold(torch.nn.Module):  # a "policy": the standing holding torques
        def forward(self, td):
            return td.set("action", task.rest_controls.expand(n, 2).clone())

    cfg = EvaluationConfig(num_initial_conditions=n, conditions=("undisturbed",))
    cfg.baseline = "open_loop"
    res = evaluate_policies(task, {"none": Hold()}, init, cfg, baseline=baseline)
    torch.testing.assert_close(res["traces"]["baseline"]["action"], actions[0], rtol=0, atol=0)
    assert res["baseline_mode"] == "open_loop"
    assert set(res["rollouts"]["undisturbed"]["none"]["upright"].tolist()) <= {0.0, 1.0}
    gaps = res["traces"]["none"]["contact_gap"]
    assert gaps.shape == (T + 1, 2) and bool((gaps[0] < 0.0).any())  # starts standing
    report = build_report(res)
    text = render_markdown(report)
    assert "open loop" in text and "Rollouts ending upright (%)" in text
    assert "Rollouts ending upright at the target (%)" in text
    m = res["rollouts"]["undisturbed"]["none"]
    want = m["upright"].bool() & (m["task_error"] <= task.target_tolerance)
    assert m["reached"].bool().tolist() == want.tolist()
    assert report["results"]["undisturbed"]["none"]["reached_percent"] == pytest.approx(
        100.0 * float(m["reached"].mean())
    )
    paths = make_plots(res, tmp_path)
    assert (tmp_path / "rollout.png") in paths
    with pytest.raises(ValueError, match=r"evaluation\.baseline"):
        load_config({"task": {"name": "hopper_hop"}, "evaluation": {"baseline": "bogus"}})


def test_upright_percent_counts_the_rollouts_standing_at_the_end():
    """``upright_percent`` of the report is the share of rollouts whose final PyBullet state
    stands by the task's definition (torso pitch within ±0.5 rad, base above 0.5 m), checked
    here on a hand rollout: from rest, holding the standing torques for 12 steps, the hopper
    stands; pitched 0.8 rad it does not (2 of 3 upright: 66.7 %, not 0 or 100)."""
    from tensordict import TensorDict

    from torchrl_veronica.collectors import evaluate_policies, rollout
    from torchrl_veronica.config import EvaluationConfig
    from torchrl_veronica.evaluation import build_report

    short = make_task("hopper_hop", horizon=12)
    short.dynamics.double()
    n, T = 3, short.horizon
    init = short.sample(n, generator=torch.Generator().manual_seed(3))
    init["state"][0] = short.rest_state
    init["state"][1] = short.rest_state
    init["state"][1, 2] = 0.8  # torso pitch (rad)

    class Hold(torch.nn.Module):
        def forward(self, td):
            return td.set("action", short.rest_controls.expand(td.batch_size[0], 2).clone())

    env = BulletTaskEnv(short, n, seed=0)
    try:
        final = rollout(env, Hold(), init, T)["next", "state"][:, -1]
    finally:
        env.close()
    standing = (final[:, 2].abs() < 0.5) & (final[:, 1] > 0.5)
    assert standing.tolist() == [True, False, True]
    baseline = TensorDict(
        {
            "action": torch.zeros(n, T, 2, dtype=torch.float64),
            "state": torch.zeros(n, T + 1, 10, dtype=torch.float64),
            "feedback_gain": torch.zeros(n, T, 2, 10, dtype=torch.float64),
            "cost": torch.ones(n, dtype=torch.float64),
        },
        batch_size=[n],
    )
    cfg = EvaluationConfig(num_initial_conditions=n, conditions=("undisturbed",))
    cfg.baseline = "open_loop"
    res = evaluate_policies(short, {"none": Hold()}, init, cfg, baseline=baseline)
    got = build_report(res)["results"]["undisturbed"]["none"]["upright_percent"]
    assert got == pytest.approx(100.0 * 2 / 3)


def test_designed_hop_controller_as_a_policy_replays_the_warm_start(task):
    """``DesignedHopController`` rolled out as a TensorDict policy in ``TorchTaskEnv`` applies
    exactly the warm start's controls over the crouch, push and take-off (both close the same
    loop on the same model), within the torque limits."""
    from torchrl_veronica.collectors import rollout
    from torchrl_veronica.tasks.hopper_hop import DesignedHopController

    init = task.sample(2, generator=torch.Generator().manual_seed(4))
    warm = task.initial_actions(init["state"])
    traj = rollout(TorchTaskEnv(task, batch_size=2), DesignedHopController(task), init, 30)
    torch.testing.assert_close(traj["action"], warm[:, :30].to(traj["action"]))
    assert float(warm.abs().max()) <= 60.0


def test_bullet_rollout_does_not_depend_on_what_ran_before(task):
    """A PyBullet rollout with contacts equals the same rollout in a fresh env after another
    policy has run in this one (a full reset restores the contact-free world: no contact
    cache of the earlier rollout warm-starts the solver)."""
    from torchrl_veronica.collectors import OpenLoopPolicy, rollout
    from torchrl_veronica.tasks.hopper_hop import DesignedHopController

    init = task.sample(3, generator=torch.Generator().manual_seed(8))
    hold = OpenLoopPolicy(task.rest_controls.expand(3, 40, 2).clone())
    used = BulletTaskEnv(task, 3, seed=0)
    fresh = BulletTaskEnv(task, 3, seed=0)
    try:
        rollout(used, DesignedHopController(task), init, 40)  # hops: contacts made and broken
        after = rollout(used, hold, init, 40)
        hold.t = 0
        alone = rollout(fresh, hold, init, 40)
    finally:
        used.close()
        fresh.close()
    assert torch.equal(after["next", "state"], alone["next", "state"])


def _failure_modes_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "hopper_failure_modes.py"
    spec = importlib.util.spec_from_file_location("hopper_failure_modes", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_failure_modes_script_counts_and_one_step_errors_by_hand(task):
    """``scripts/hopper_failure_modes.py``: hand-made rollouts (standing; lifted 5 cm for six
    steps then collapsed; collapsed at once) give the hand counts of lift-offs and falls;
    the one-step error is 0 on transitions made by the model itself and, in double support at
    the rest equilibrium, below 1e-6."""
    script = _failure_modes_script()
    T = 20
    rest = task.rest_state.expand(3, T + 1, 10).clone()
    rest[1, 5:11, 1] += 0.05  # airborne at steps 5..10
    rest[1, 12:, 1] = 0.3  # collapsed (base below 0.5 m) from step 12
    rest[2, 3:, 1] = 0.3  # collapsed at step 3, never airborne
    got = script.fall_breakdown(task, rest)
    assert got == {
        "rollouts": 3,
        "flew": 1,
        "fell": 2,
        "fell_before_liftoff": 1,
        "fell_after_liftoff": 1,
    }
    x_air = task.rest_state.clone()
    x_air[1] += 0.2  # in flight, falling
    u = task.rest_controls.expand(2, 2)
    states = torch.stack([x_air, task.rest_state]).unsqueeze(1)
    states = torch.cat([states, task.dynamics.step(states[:, 0], u).unsqueeze(1)], 1)
    states[1, 1] = task.rest_state  # the equilibrium: the model's step stays within 1e-6
    err = script.one_step_errors(task, states, u.unsqueeze(1))
    assert err["flight"][0] == 1 and float(err["flight"][1].abs().max()) == 0.0
    assert err["double support"][0] == 1 and float(err["double support"][1].max()) < 1e-6
    assert err["heel only"][0] == 0 and bool(err["heel only"][1].isnan().all())


def test_every_robot_of_a_large_batch_stands_on_the_ground(task):
    """60 copies of one start under the designed hop in one PyBullet world end in the same
    state (to 1e-5) and standing: every robot is on the plane, whose collision box ends at
    ±100 m (in a row 2 m apart along y, robots 50..59 stood beyond it and fell through). A grid
    too large for the plane is refused."""
    from torchrl_veronica.collectors import rollout
    from torchrl_veronica.envs.bullet_task_env import ground_grid
    from torchrl_veronica.tasks.hopper_hop import DesignedHopController

    n = 60
    one = task.sample(1, generator=torch.Generator().manual_seed(4))
    init = one.expand(n).clone()
    env = BulletTaskEnv(task, n, dtype=task.dtype)
    traj = rollout(env, DesignedHopController(task), init, 40)
    env.close()
    final = traj["next", "state"][:, -1]
    torch.testing.assert_close(final, final[:1].expand(n, 10), rtol=0, atol=1e-5)
    assert bool(task.upright(final).all())
    assert max(abs(c) for xy in ground_grid(n, 2.0) for c in xy) < 100.0
    with pytest.raises(ValueError, match=r"10000 robots 2.0 m apart do not fit.*at most 9801"):
        ground_grid(10000, 2.0)
