"""TorchTaskEnv / BulletTaskEnv: specs, reset/step contract, and agreement of the torch model
with PyBullet (an independent simulator) on the same open-loop torques."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pybullet as p
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_veronica.envs import MIN_LINK_MASS, BulletTaskEnv, TorchTaskEnv
from torchrl_veronica.tasks import make_task

# Both envs integrate the same equations in float64 (semi-implicit Euler of
# M(q) q̈ = τ - D q̇ - b(q, q̇)); they differ only by rounding (~1e-16 per step), which the
# dynamics amplify a little over 100 steps (measured ≤ 5e-12). The bounds leave 4 decades.
TOL_ONE_STEP = 1e-10
TOL_100_STEPS = 1e-7


def _double_task(name, **kw):
    task = make_task(name, **kw)
    task.dynamics.double()
    return task


@pytest.fixture(scope="module")
def cartpole():
    return _double_task("cartpole_swingup")


@pytest.fixture(scope="module")
def kuka3():
    return _double_task("kuka3_reach")


@pytest.fixture(scope="module")
def pick_place():
    return _double_task("kuka_pick_place")


def _holding_torques(task, state, g, scale):
    """Gravity compensation of the right branch plus bounded random torques (stays far from
    the joint limits, which only the simulator has)."""
    if task.name == "cartpole_swingup":
        return (torch.rand(state.shape[0], 1, generator=g, dtype=torch.float64) * 2 - 1) * scale
    nq = task.nq
    q = state[:, :nq]
    z = torch.zeros_like(q)
    if task.name == "kuka_pick_place":
        flag = state[:, 2 * nq :]
        dyn = task.dynamics
        grav = flag * dyn.loaded.model.inverse_dynamics(q, z, z) + (
            1 - flag
        ) * dyn.free.model.inverse_dynamics(q, z, z)
    else:
        grav = task.dynamics.model.inverse_dynamics(q, z, z)
    return grav + (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * scale


@pytest.mark.parametrize("name", ["cartpole_swingup", "kuka3_reach", "kuka_pick_place"])
def test_check_env_specs(name):
    task = make_task(name)
    for env in (TorchTaskEnv(task, 3, seed=0), BulletTaskEnv(task, 2, seed=0)):
        check_env_specs(env, seed=0)
        td = env.reset()
        assert set(td.keys()) >= {"observation", "state", "goal", "done", "truncated"}
        assert td["observation"].shape == (env.batch_size[0], task.obs_dim)
        env.close()


@pytest.mark.parametrize("name", ["cartpole_swingup", "kuka3_reach", "kuka_pick_place"])
def test_torch_and_bullet_agree_on_open_loop_torques(name, request):
    task = request.getfixturevalue(
        {"cartpole_swingup": "cartpole", "kuka3_reach": "kuka3", "kuka_pick_place": "pick_place"}[
            name
        ]
    )
    n = 4
    init = task.sample(n, generator=torch.Generator().manual_seed(11))
    if name == "kuka_pick_place":
        init["state"][:, 6] = torch.tensor([0.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    tenv, benv = TorchTaskEnv(task, n), BulletTaskEnv(task, n)
    assert tenv.dtype == benv.dtype == torch.float64
    a, b = tenv.reset(init.clone()), benv.reset(init.clone())
    torch.testing.assert_close(a["state"], init["state"], rtol=0, atol=0)
    torch.testing.assert_close(b["state"], init["state"], rtol=0, atol=0)
    g = torch.Generator().manual_seed(12)
    errs = []
    steps = 50 if name == "kuka_pick_place" else 100  # pick-place steps both branches: slower
    for _ in range(steps):
        u = _holding_torques(task, a["state"], g, 5.0)
        a["action"], b["action"] = u, u.clone()
        a, b = tenv.step(a), benv.step(b)
        errs.append(float((a["next", "state"] - b["next", "state"]).abs().max()))
        torch.testing.assert_close(a["next", "reward"], b["next", "reward"])
        a, b = step_mdp(a), step_mdp(b)
    assert errs[0] < TOL_ONE_STEP
    assert max(errs) < TOL_100_STEPS
    # the replay really moved: not a trivially static comparison
    assert float((a["state"] - init["state"]).abs().max()) > 0.1
    benv.close()


def test_model_mismatch_changes_simulator_not_model(kuka3):
    task = kuka3
    model = task.dynamics.model
    mass_before = model.mass.clone()
    init = task.sample(2, generator=torch.Generator().manual_seed(3))
    nominal, lighter = BulletTaskEnv(task, 2), BulletTaskEnv(task, 2, mass_offset=-0.25)
    torch.testing.assert_close(model.mass, mass_before, rtol=0, atol=0)
    # simulator masses: the URDF's, each 0.25 kg lighter (independent read of the URDF)
    urdf_mass = {
        link.get("name"): float(link.find("inertial/mass").get("value"))
        for link in ET.parse(task.bullet.urdf_path).getroot().findall("link")
    }
    names = [f"lbr_iiwa_link_{k}" for k in range(1, 8)]
    want = [urdf_mass[k] - 0.25 for k in names]
    assert lighter.link_masses()[1:] == pytest.approx(want, abs=1e-12)
    assert nominal.link_masses()[1:] == pytest.approx([urdf_mass[k] for k in names], abs=1e-12)
    a, b = nominal.reset(init.clone()), lighter.reset(init.clone())
    g = torch.Generator().manual_seed(4)
    for _ in range(20):
        u = _holding_torques(task, a["state"], g, 0.0)  # the nominal model's gravity torques
        a["action"], b["action"] = u, u.clone()
        a, b = step_mdp(nominal.step(a)), step_mdp(lighter.step(b))
    assert float((a["state"] - b["state"]).abs().max()) > 1e-3
    # the nominal simulator still agrees with the (unchanged) model
    x = init["state"]
    g = torch.Generator().manual_seed(4)
    for _ in range(20):
        x = task.dynamics.step(x, _holding_torques(task, x, g, 0.0))
    assert float((a["state"] - x).abs().max()) < TOL_100_STEPS
    torch.testing.assert_close(model.mass, mass_before, rtol=0, atol=0)
    nominal.close()
    lighter.close()


def test_mass_offset_floor_and_bad_values(cartpole):
    # cartpole_swingup.urdf: slideBar 0 kg (massless, untouched), cart 1 kg, pole 0.1 kg
    env = BulletTaskEnv(cartpole, 1, mass_offset=-0.0999)
    assert env.link_masses() == pytest.approx([0.0, 0.9001, 0.0001], abs=1e-12)
    env.close()
    for offset in (-0.1, -0.25):  # the pole at 0 or -0.15 kg: refused, naming it
        with pytest.raises(ValueError, match=r"'pole' \(0.1 kg -> .*must be > -0.1 kg"):
            BulletTaskEnv(cartpole, 1, mass_offset=offset)
    # floored explicitly: cart 1 kg -> 0.75; pole 0.1 kg -> the floor
    env = BulletTaskEnv(cartpole, 1, mass_offset=-0.25, mass_floor=MIN_LINK_MASS)
    assert env.link_masses() == pytest.approx([0.0, 0.75, MIN_LINK_MASS])
    env.close()
    with pytest.raises(ValueError, match="mass_floor must be > 0"):
        BulletTaskEnv(cartpole, 1, mass_offset=-0.25, mass_floor=0.0)
    with pytest.raises(ValueError, match="mass_offset"):
        BulletTaskEnv(cartpole, 1, mass_offset=float("nan"))
    with pytest.raises(ValueError, match="mass_offset"):
        BulletTaskEnv(cartpole, 1, mass_offset="heavy")


def test_reset_given_sampled_seeded_and_partial(kuka3):
    task = kuka3
    e1, e2, e3 = (
        TorchTaskEnv(task, 5, seed=7),
        TorchTaskEnv(task, 5, seed=7),
        TorchTaskEnv(task, 5, seed=8),
    )
    r1, r2, r3 = e1.reset(), e2.reset(), e3.reset()
    torch.testing.assert_close(r1["state"], r2["state"], rtol=0, atol=0)
    assert not torch.equal(r1["state"], r3["state"])
    ref = task.sample(5, generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(r1["state"], ref["state"])  # sampled from the task
    torch.testing.assert_close(r1["goal"], ref["goal"])
    given = task.sample(5, generator=torch.Generator().manual_seed(1))
    td = e1.reset(given.clone())
    torch.testing.assert_close(td["state"], given["state"], rtol=0, atol=0)
    torch.testing.assert_close(td["goal"], given["goal"], rtol=0, atol=0)
    torch.testing.assert_close(td["observation"], task.observation(given["state"], given["goal"]))
    assert int(td["step_count"].max()) == 0 and not bool(td["done"].any())
    # partial reset: only the rows flagged in "_reset" get new initial conditions
    td["action"] = torch.zeros(5, 3, dtype=torch.float64)
    td = step_mdp(e1.step(td))
    before = td["state"].clone()
    mask = torch.tensor([True, False, True, False, False]).unsqueeze(-1)
    out = e1.reset(TensorDict({"_reset": mask}, batch_size=[5]))
    assert not torch.equal(out["state"][0], before[0])
    # a Bullet env honours given initial conditions too
    benv = BulletTaskEnv(task, 5, seed=7)
    torch.testing.assert_close(benv.reset()["state"], ref["state"])
    torch.testing.assert_close(benv.reset(given.clone())["state"], given["state"])
    benv.close()


def test_truncated_at_horizon_and_reward_is_negative_stage_cost():
    task = _double_task("kuka3_reach", horizon=4)
    env = TorchTaskEnv(task, 3, seed=0)
    roll = env.rollout(10, break_when_any_done=True)
    assert roll.shape == (3, 4)
    done = roll["next", "done"].squeeze(-1)
    assert done[:, -1].all() and not done[:, :-1].any()
    torch.testing.assert_close(roll["next", "truncated"], roll["next", "done"])
    assert not roll["next", "terminated"].any()
    assert roll["next", "step_count"][:, -1].eq(4).all()
    # reward = -(x̂ᵀQx̂ + uᵀRu) with x̂ = x - [goal, 0], by hand
    x, u, goal = roll["state"], roll["action"], roll["goal"]
    xh = x - torch.cat([goal, torch.zeros_like(goal)], -1)
    q = torch.tensor([1.0] * 3 + [0.1] * 3, dtype=torch.float64)
    ref = -((xh**2 * q).sum(-1) + 1e-4 * (u**2).sum(-1))
    torch.testing.assert_close(roll["next", "reward"].squeeze(-1), ref)


def test_actions_are_clipped_to_the_control_box(cartpole):
    env = TorchTaskEnv(cartpole, 2, seed=0)
    td = env.reset()
    big = td.clone().set("action", torch.tensor([[1e4], [-1e4]], dtype=torch.float64))
    lim = td.clone().set("action", torch.tensor([[20.0], [-20.0]], dtype=torch.float64))
    torch.testing.assert_close(env.step(big)["next", "state"], env.step(lim)["next", "state"])


@pytest.mark.parametrize("env_cls", [TorchTaskEnv, BulletTaskEnv])
@pytest.mark.parametrize("size", [3, [3], (3,), torch.Size([3]), torch.tensor(3)])
def test_batch_size_as_int_list_or_torch_size(cartpole, env_cls, size):
    env = env_cls(cartpole, size, seed=0)
    try:
        assert env.batch_size == torch.Size([3])
        td = env.rollout(2)
        assert td["next", "state"].shape == (3, 2, 4)
    finally:
        env.close()
    if env_cls is TorchTaskEnv:  # TorchRL's keyword spelling
        assert TorchTaskEnv(cartpole, batch_size=torch.Size([3])).batch_size == (3,)


@pytest.mark.parametrize("env_cls", [TorchTaskEnv, BulletTaskEnv])
@pytest.mark.parametrize(
    "size, shown",
    [
        (0, "got 0"),
        (-2, "got -2"),
        (2.5, "got 2.5"),
        (True, "got True"),
        ("4", "got '4'"),
        ([], r"got \[\]"),
        ([2, 3], r"one dimension, got \[2, 3\]"),
        (torch.Size([2, 3]), r"one dimension, got torch.Size\(\[2, 3\]\)"),
        ([0], r"got \[0\]"),
    ],
)
def test_bad_batch_size_names_the_value(cartpole, env_cls, size, shown):
    name = "batch_size" if env_cls is TorchTaskEnv else "num_envs"
    with pytest.raises(ValueError, match=rf"{name} must be .*positive integer.*{shown}"):
        env_cls(cartpole, size)


def test_bad_input_raises(cartpole):
    with pytest.raises(ValueError, match="batch_size"):
        TorchTaskEnv(cartpole, 0)
    with pytest.raises(ValueError, match="Task"):
        TorchTaskEnv("cartpole_swingup", 2)
    env = TorchTaskEnv(cartpole, 2)
    with pytest.raises(ValueError, match="'state' must have shape"):
        env.reset(TensorDict({"state": torch.zeros(2, 3)}, batch_size=[2]))
    td = env.reset()
    with pytest.raises(ValueError, match="'action' must have shape"):
        env.step(td.set("action", torch.zeros(2, 2, dtype=torch.float64)))


def test_close_disconnects(cartpole):
    env = BulletTaskEnv(cartpole, 2)
    cid = env._client
    assert p.getConnectionInfo(cid)["isConnected"] == 1
    env.close()
    assert p.getConnectionInfo(cid)["isConnected"] == 0
    assert env.is_closed


def test_cartpole_pole_falls_like_a_pendulum(cartpole):
    """Sanity of the swing-up model: released near upright at rest, the pole's angular
    acceleration is (m g l sin θ) / (J - (m l cos θ)² / (M + m)) (cart free, no force)."""
    env = TorchTaskEnv(cartpole, 1)
    th = 0.1
    td = env.reset(
        TensorDict(
            {"state": torch.tensor([[0.0, th, 0.0, 0.0]], dtype=torch.float64)}, batch_size=[1]
        )
    )
    td["action"] = torch.zeros(1, 1, dtype=torch.float64)
    qd = env.step(td)["next", "state"][0, 3]
    m, M, l, g_ = 0.1, 1.0, 0.5, 9.81
    J = 0.1 * (0.05**2 + 1.0) / 12 + m * l**2
    acc = m * g_ * l * math.sin(th) / (J - (m * l * math.cos(th)) ** 2 / (M + m))
    assert float(qd) == pytest.approx(acc * cartpole.dt, rel=1e-9)
