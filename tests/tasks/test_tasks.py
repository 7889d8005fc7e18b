"""Tasks: registry, shapes, seeded samplers, costs and task errors against hand computations
and PyBullet's forward kinematics."""

from __future__ import annotations

import math
import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import torch

from torchrl_veronica.tasks import TASKS, BulletInfo, make_task

EXPECTED = {  # name: (nx, nu, ng, obs_dim, T)
    "cartpole_swingup": (4, 1, 0, 4, 60),
    "kuka3_reach": (6, 3, 3, 9, 300),
    "kuka5_reach": (10, 5, 5, 15, 300),
    "kuka7_reach": (14, 7, 7, 21, 200),
    "kuka_pick_place": (7, 3, 3, 10, 300),
    "hopper_hop": (10, 2, 1, 11, 80),
    "urdf_reach": (6, 3, 3, 9, 150),
}
# urdf_reach has no default robot: the tests build it on the Franka Panda of pybullet_data.
PANDA3 = ["panda_joint2", "panda_joint4", "panda_joint6"]
ARGS = {
    "urdf_reach": {
        "urdf": "franka_panda/panda.urdf",
        "ee_link": "panda_hand",
        "active_joints": PANDA3,
    }
}


def _make(name, **kw):
    return make_task(name, **ARGS.get(name, {}), **kw)


# Heights (m) of the iiwa joint origins along the straight-up arm (URDF joint <origin> z/y).
KUKA_OFFSETS = [0.1575, 0.2025, 0.2045, 0.2155, 0.1845, 0.2155, 0.081]


@pytest.fixture(scope="module")
def tasks():
    return {name: _make(name) for name in TASKS}


def test_registry_names_and_dimensions(tasks):
    assert sorted(TASKS) == sorted(EXPECTED)
    for name, (nx, nu, ng, obs, T) in EXPECTED.items():
        task = tasks[name]
        assert (task.state_dim, task.control_dim, task.goal_dim, task.obs_dim, task.horizon) == (
            nx,
            nu,
            ng,
            obs,
            T,
        ), name
        assert task.Q.shape == (nx, nx) and task.Qf.shape == (nx, nx) and task.R.shape == (nu, nu)
        assert isinstance(task.bullet, BulletInfo)
        assert task.measured_mask.shape == (obs,) and task.measured_mask.dtype == torch.bool
        init = task.sample(5, generator=torch.Generator().manual_seed(0))
        assert init["state"].shape == (5, nx) and init["goal"].shape == (5, ng)
        obs_t = task.observation(init["state"], init["goal"])
        assert obs_t.shape == (5, obs)
        assert task.goal_state(init["goal"]).shape == (5, nx)


def test_make_task_errors_and_overrides():
    with pytest.raises(ValueError, match=r"unknown task 'nope'.*kuka3_reach"):
        make_task("nope")
    with pytest.raises(ValueError, match="bogus"):
        make_task("kuka3_reach", bogus=1)
    task = make_task("kuka3_reach", horizon=7, dt=0.02, control_weight=1e-3)
    assert task.horizon == 7 and task.dt == 0.02
    torch.testing.assert_close(task.R, 1e-3 * torch.eye(3))
    with pytest.raises(ValueError, match="horizon"):
        make_task("cartpole_swingup", horizon=0)
    with pytest.raises(ValueError, match="Q must be"):
        make_task("cartpole_swingup", Q=torch.ones(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        make_task("cartpole_swingup", Q=-torch.ones(4))
    with pytest.raises(ValueError, match="dt"):
        make_task("kuka5_reach", dt=-1.0)
    with pytest.raises(ValueError, match="grasp_probability"):
        make_task("kuka_pick_place", grasp_probability=2.0)


def test_samplers_seeded_and_inside_documented_boxes(tasks):
    for name, task in tasks.items():
        a = task.sample(400, generator=torch.Generator().manual_seed(3))
        b = task.sample(400, generator=torch.Generator().manual_seed(3))
        c = task.sample(400, generator=torch.Generator().manual_seed(4))
        assert torch.equal(a["state"], b["state"]) and torch.equal(a["goal"], b["goal"]), name
        assert not torch.equal(a["state"], c["state"]), name
    cp = tasks["cartpole_swingup"].sample(400, generator=torch.Generator().manual_seed(0))
    x = cp["state"].double()
    lo = torch.tensor([-0.5, math.pi - 0.6, -0.5, -0.5], dtype=torch.float64)
    hi = torch.tensor([0.5, math.pi + 0.6, 0.5, 0.5], dtype=torch.float64)
    assert bool(((x >= lo - 1e-6) & (x <= hi + 1e-6)).all())
    assert bool((x.amax(0) - x.amin(0) > 0.8 * (hi - lo)).all())  # the box is really used
    k3 = tasks["kuka3_reach"].sample(400, generator=torch.Generator().manual_seed(0))
    assert k3["state"][:, :3].abs().max() <= 1.0 and k3["state"][:, 3:].abs().max() <= 0.2
    assert k3["goal"].abs().max() <= 1.0 and k3["goal"].abs().max() > 0.95
    pp = tasks["kuka_pick_place"].sample(400, generator=torch.Generator().manual_seed(0))
    flag = pp["state"][:, 6]
    assert set(flag.tolist()) == {0.0, 1.0}
    assert 0.4 < float(flag.mean()) < 0.6


def test_pick_place_observation_layout_and_masks(tasks):
    task = tasks["kuka_pick_place"]
    state = torch.arange(7.0).unsqueeze(0)
    goal = torch.tensor([[10.0, 11.0, 12.0]])
    obs = task.observation(state, goal)
    torch.testing.assert_close(obs, torch.tensor([[0, 1, 2, 3, 4, 5, 10, 11, 12, 6.0]]))
    assert task.measured_mask.tolist() == [True] * 6 + [False] * 4
    assert task.state_measured_mask.tolist() == [True] * 6 + [False]
    k3 = tasks["kuka3_reach"]
    assert k3.measured_mask.tolist() == [True] * 6 + [False] * 3
    assert tasks["cartpole_swingup"].measured_mask.tolist() == [True] * 4
    # the loaded branch carries 5 kg at the flange: holding joint 2 tilted by θ (rest of the
    # arm straight) costs m g R sin θ more torque, R = flange height above joint 2 (0.901 m)
    dyn = task.dynamics
    q = torch.tensor([[0.8, 0.0, 0.0]])
    z = torch.zeros_like(q)
    extra = dyn.loaded.model.inverse_dynamics(q, z, z) - dyn.free.model.inverse_dynamics(q, z, z)
    radius = sum(KUKA_OFFSETS) - sum(KUKA_OFFSETS[:2])
    assert abs(abs(float(extra[0, 0])) - 5.0 * 9.81 * radius * math.sin(0.8)) < 1e-3
    x = torch.zeros(2, 7)
    x[1, 6] = 1.0
    nxt = dyn.step(x, torch.zeros(2, 3))
    assert nxt[0, 6] == 0.0 and nxt[1, 6] == 1.0  # the flag is carried


def test_costs_equal_hand_computation(tasks):
    task = tasks["kuka3_reach"]
    g = torch.Generator().manual_seed(1)
    x = torch.randn(4, 6, generator=g, dtype=torch.float64)
    u = torch.randn(4, 3, generator=g, dtype=torch.float64) * 50
    goal = torch.randn(4, 3, generator=g, dtype=torch.float64)
    xh = x.numpy() - np.concatenate([goal.numpy(), np.zeros((4, 3))], 1)
    Q = np.diag([1.0] * 3 + [0.1] * 3)
    Qf = np.diag([1e4] * 3 + [100.0] * 3)
    ref_stage = np.einsum("bi,ij,bj->b", xh, Q, xh) + 1e-4 * (u.numpy() ** 2).sum(1)
    ref_term = np.einsum("bi,ij,bj->b", xh, Qf, xh)
    np.testing.assert_allclose(task.stage_cost(x, u, goal).numpy(), ref_stage, rtol=1e-6)
    np.testing.assert_allclose(task.terminal_cost(x, goal).numpy(), ref_term, rtol=1e-6)
    at_goal = task.goal_state(goal)
    assert float(task.stage_cost(at_goal, torch.zeros_like(u), goal).abs().max()) == 0.0
    cp = tasks["cartpole_swingup"]
    xc = torch.tensor([[0.5, 3.0, -1.0, 2.0]], dtype=torch.float64)
    e = torch.zeros(1, 0, dtype=torch.float64)
    ref = 1 * 0.25 + 10 * 9 + 0.1 * 1 + 0.1 * 4 + 1e-3 * 16
    torch.testing.assert_close(
        cp.stage_cost(xc, torch.tensor([[4.0]], dtype=torch.float64), e),
        torch.tensor([ref], dtype=torch.float64),
    )


def test_bad_shapes_raise(tasks):
    task = tasks["kuka3_reach"]
    with pytest.raises(ValueError, match="last dim 6"):
        task.observation(torch.zeros(2, 5), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="goal must have last dim 3"):
        task.task_error(torch.zeros(2, 6), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="u must have last dim 3"):
        task.stage_cost(torch.zeros(2, 6), torch.zeros(2, 2), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="n must be"):
        task.sample(-1)


def test_kuka_task_error_zero_at_goal_and_hand_computed(tasks):
    for name in ("kuka3_reach", "kuka5_reach", "kuka7_reach", "kuka_pick_place"):
        task = tasks[name]
        init = task.sample(6, generator=torch.Generator().manual_seed(2))
        at_goal = task.goal_state(init["goal"])
        if name == "kuka_pick_place":
            at_goal[:, 6] = init["state"][:, 6]
        err = task.task_error(at_goal, init["goal"])
        assert float(err.abs().max()) < 1e-6, name
    # Planar arm straight up at q = 0: rotating joint 2 (or 4) alone moves the flange on a
    # circle about that joint of radius = flange height - joint height; chord 2 R sin(θ/2).
    task = tasks["kuka3_reach"]
    task.dynamics.double()
    top = sum(KUKA_OFFSETS)
    cases = ((0, sum(KUKA_OFFSETS[:2]), 0.5), (1, sum(KUKA_OFFSETS[:4]), -0.9))
    for idx, joint_height, th in cases:
        state = torch.zeros(1, 6, dtype=torch.float64)
        state[0, idx] = th
        radius = top - joint_height
        err = task.task_error(state, torch.zeros(1, 3, dtype=torch.float64))
        assert abs(float(err) - 2 * radius * math.sin(abs(th) / 2)) < 1e-9
    task.dynamics.float()


def _bullet_link_frame(urdf, joints, q, link):
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(urdf, useFixedBase=True, physicsClientId=cid)
        for j, v in zip(joints, q, strict=True):
            p.resetJointState(body, j, float(v), physicsClientId=cid)
        st = p.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=cid)
        rot = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.array(st[4]), rot
    finally:
        p.disconnect(cid)


def test_kuka7_task_error_equals_pybullet_distance(tasks):
    task = tasks["kuka7_reach"]
    urdf = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
    g = torch.Generator().manual_seed(5)
    q = (torch.rand(7, generator=g, dtype=torch.float64) * 2 - 1) * 1.5
    goal = (torch.rand(7, generator=g, dtype=torch.float64) * 2 - 1) * 1.5
    pa, _ = _bullet_link_frame(urdf, range(7), q.tolist(), 6)
    pb_, _ = _bullet_link_frame(urdf, range(7), goal.tolist(), 6)
    state = torch.cat([q, torch.zeros(7, dtype=torch.float64)]).unsqueeze(0).float()
    err = task.task_error(state, goal.unsqueeze(0).float())
    assert abs(float(err) - np.linalg.norm(pa - pb_)) < 1e-5


def test_cartpole_task_error_pole_tip_distance(tasks):
    task = tasks["cartpole_swingup"]
    e = torch.zeros(1, 0, dtype=torch.float64)
    upright = torch.zeros(1, 4, dtype=torch.float64)
    assert float(task.task_error(upright, e)) == 0.0
    hanging = torch.tensor([[0.0, math.pi, 0.0, 0.0]], dtype=torch.float64)
    assert abs(float(task.task_error(hanging, e)) - 2.0) < 1e-12
    # hand-made: cart at 0.3, pole horizontal -> tip at (1.3, 0) vs (0, 1)
    state = torch.tensor([[0.3, math.pi / 2, 5.0, 5.0]], dtype=torch.float64)
    assert abs(float(task.task_error(state, e)) - math.sqrt(1.3**2 + 1.0)) < 1e-12
    # and PyBullet's pole frame: tip = frame origin + R e_z (1 m), relative to the upright tip
    for x, th in ((0.3, 0.7), (-1.1, -2.5)):
        pos, rot = _bullet_link_frame(task.bullet.urdf_path, (0, 1), (x, th), 1)
        tip = pos + rot @ np.array([0.0, 0.0, 1.0])
        ref = np.linalg.norm(tip - np.array([0.0, 0.0, 1.0]))
        got = task.task_error(torch.tensor([[x, th, 0.0, 0.0]], dtype=torch.float64), e)
        assert abs(float(got) - ref) < 1e-6  # PyBullet's link state is single precision


def test_cartpole_reached_is_the_pole_balanced_on_any_revolution(tasks):
    """Hand-made states: upright at 0 and at 2π (cart anywhere) succeed; 0.3 rad off, hanging,
    or spinning through upright at 5 rad/s do not; just inside both bounds does."""
    task = tasks["cartpole_swingup"]
    states = torch.tensor(
        [
            [0.0, 0.0, 0.0, 0.0],
            [2.0, 2 * math.pi + 0.1, 1.0, -0.5],
            [0.0, -0.3, 0.0, 0.0],
            [0.0, math.pi, 0.0, 0.0],
            [0.0, 0.0, 0.0, 5.0],
            [0.0, 0.199, 0.0, -0.999],
        ],
        dtype=torch.float64,
    )
    got = task.reached(states, torch.zeros(6, 0, dtype=torch.float64))
    assert got.tolist() == [True, True, False, False, False, True]
    assert not hasattr(task, "upright")  # DAgger's fall test (``relabel_times``) stays off


def test_cartpole_urdf_pole_inertia_is_the_box_value(tasks):
    task = tasks["cartpole_swingup"]
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(
            task.bullet.urdf_path,
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        mass, _, inertia = p.getDynamicsInfo(body, 1, physicsClientId=cid)[:3]
    finally:
        p.disconnect(cid)
    assert mass == pytest.approx(0.1)
    assert inertia[1] == pytest.approx(0.1 * (0.05**2 + 1.0) / 12)


@pytest.mark.parametrize("name", ["kuka3_reach", "kuka5_reach", "kuka_pick_place"])
def test_kuka_warm_start_is_bounded_and_reaches_towards_the_goal(name):
    task = make_task(name, horizon=100)
    init = task.sample(4, generator=torch.Generator().manual_seed(0))
    x_goal = task.goal_state(init["goal"])
    u = task.initial_actions(init["state"], x_goal)
    assert u.shape == (4, task.horizon, task.control_dim)
    assert bool((u <= task.control_high + 1e-9).all() and (u >= task.control_low - 1e-9).all())
    x = init["state"].to(task.dtype)
    for t in range(task.horizon):
        x = task.dynamics.step(x, u[:, t])
    before = task.task_error(init["state"], init["goal"])
    after = task.task_error(x, init["goal"])
    # 1 s of computed-torque PD (k_p = 30, k_d = 8) with the right gravity model (payload
    # included when grasped: with the free arm's g(q) the loaded arms sag, ending > 0.48 m away)
    # closes most of the distance.
    assert bool((after < 0.5 * before + 0.05).all()), (before, after)
    assert float(after.mean()) < 0.2 * float(before.mean()), (before, after)
    with pytest.raises(ValueError, match="goal_state"):
        task.initial_actions(init["state"], x_goal[:2])


def _bullet_link_positions(urdf, positions: dict[int, float], link_name: str, qs) -> np.ndarray:
    """World positions of ``link_name`` by PyBullet's forward kinematics (``getLinkState``) for
    each row of ``qs`` (values of the joints listed first in ``positions``; the other joints
    of ``positions`` keep their value)."""
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(urdf, useFixedBase=True, physicsClientId=cid)
        names = [
            p.getJointInfo(body, j, physicsClientId=cid)[12].decode()
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        ]
        link = names.index(link_name)
        out = []
        for q in qs:
            for j, v in {**positions, **dict(zip(positions, q, strict=False))}.items():
                p.resetJointState(body, j, float(v), physicsClientId=cid)
            st = p.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=cid)
            out.append(st[4])
        return np.array(out)
    finally:
        p.disconnect(cid)


@pytest.mark.parametrize("name", ["kuka5_reach", "kuka_pick_place"])
def test_kuka_task_error_equals_pybullet_link_state_distance(name):
    """Task error = distance of the flange (the task's ``ee_link``) at ``q`` and at ``q_goal``
    by PyBullet's own forward kinematics, on the original URDF with the inactive joints at
    their locked positions; the grasp flag plays no part."""
    task = make_task(name)
    info = task.bullet
    init = task.sample(6, generator=torch.Generator().manual_seed(7))
    state, goal = init["state"].double(), init["goal"].double()
    nq = len(info.joint_indices)
    state[:, :nq] = 1.4 * state[:, :nq]  # beyond the sampling box, still inside the URDF
    positions = {j: 0.0 for j in info.joint_indices}
    positions.update(info.locked_positions)
    at_q = _bullet_link_positions(info.urdf_path, positions, task.ee_link, state[:, :nq])
    at_goal = _bullet_link_positions(info.urdf_path, positions, task.ee_link, goal)
    want = np.linalg.norm(at_q - at_goal, axis=-1)
    got = task.task_error(state.to(task.dtype), goal.to(task.dtype)).double().numpy()
    assert want.min() > 0.05  # far from the goal: a real distance
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)
    ee = task.end_effector(state[:, :nq].to(task.dtype)).double().numpy()
    np.testing.assert_allclose(ee, at_q, rtol=0, atol=2e-6)
    if name == "kuka_pick_place":
        flipped = state.clone()
        flipped[:, -1] = 1.0 - flipped[:, -1]
        assert torch.equal(task.task_error(flipped, goal), task.task_error(state, goal))


# What each observation entry is, by hand from the tasks' docstrings: (name, kind, unit).
def _joints(names, units):
    return [(f"q[{n}]", "q", u) for n, u in zip(names, units, strict=True)] + [
        (f"qd[{n}]", "qd", f"{u}/s") for n, u in zip(names, units, strict=True)
    ]


KUKA3 = ["lbr_iiwa_joint_2", "lbr_iiwa_joint_4", "lbr_iiwa_joint_6"]
LAYOUTS = {
    "cartpole_swingup": _joints(["slider_to_cart", "cart_to_pole"], ["m", "rad"]),
    "kuka3_reach": _joints(KUKA3, ["rad"] * 3) + [(f"q_goal[{j}]", "goal", "rad") for j in KUKA3],
    "kuka_pick_place": _joints(KUKA3, ["rad"] * 3)
    + [(f"q_goal[{j}]", "goal", "rad") for j in KUKA3]
    + [("grasp_flag", "flag", "1")],
    "urdf_reach": _joints(PANDA3, ["rad"] * 3) + [(f"q_goal[{j}]", "goal", "rad") for j in PANDA3],
    "hopper_hop": [
        *_joints(["slide_x", "slide_z", "pitch", "hip", "knee"], ["m"] * 2 + ["rad"] * 3),
        ("x_target", "goal", "m"),
    ],
}


@pytest.mark.parametrize("name", TASKS)
def test_observation_layout_says_where_each_entry_comes_from(name):
    """Entry i of the layout names what ``observation`` puts at i: the joint's q (state index =
    its place in the joint list), q̇ (that + nq), the k-th goal entry, or the flag (last state
    entry); the measured entries are the q and q̇ ones (``measured_mask``)."""
    task = _make(name)
    layout = task.observation_layout()
    if name in LAYOUTS:
        assert [(e["name"], e["kind"], e["unit"]) for e in layout] == LAYOUTS[name]
    _check_layout(task, layout)


def test_wrapped_cartpole_observes_cos_and_sin_of_the_pole_angle():
    """``wrap_angle=True``: ``[x, cos θ, sin θ, ẋ, θ̇]``, all measured, periodic in θ."""
    task = make_task("cartpole_swingup", wrap_angle=True)
    layout = task.observation_layout()
    assert [(e["name"], e["kind"], e["unit"]) for e in layout] == [
        ("q[slider_to_cart]", "q", "m"),
        ("cos(q[cart_to_pole])", "cos_q", "1"),
        ("sin(q[cart_to_pole])", "sin_q", "1"),
        ("qd[slider_to_cart]", "qd", "m/s"),
        ("qd[cart_to_pole]", "qd", "rad/s"),
    ]
    _check_layout(task, layout)
    e = torch.zeros(1, 0, dtype=task.dtype)
    s = torch.tensor([[0.3, 0.7, -0.2, 1.5]], dtype=task.dtype)
    turned = s + torch.tensor([[0.0, 2 * math.pi, 0.0, 0.0]], dtype=task.dtype)
    torch.testing.assert_close(task.observation(turned, e), task.observation(s, e))
    assert task.observation(s, e)[0, 1] == pytest.approx(math.cos(0.7))


def _check_layout(task, layout):
    assert len(layout) == task.obs_dim
    state = torch.arange(1, task.state_dim + 1, dtype=task.dtype)[None] / 8
    goal = -torch.arange(1, task.goal_dim + 1, dtype=task.dtype)[None] / 4
    obs = task.observation(state, goal)[0]
    joints = task.bullet.model.joint_names
    goals = iter(range(task.goal_dim))
    for i, e in enumerate(layout):
        if e["kind"] == "q":
            want = state[0, joints.index(e["joint"])]
        elif e["kind"] == "qd":
            want = state[0, len(joints) + joints.index(e["joint"])]
        elif e["kind"] in ("cos_q", "sin_q"):
            f = torch.cos if e["kind"] == "cos_q" else torch.sin
            want = f(state[0, joints.index(e["joint"])])
        elif e["kind"] == "goal":
            want = goal[0, next(goals)]
        else:
            assert e["kind"] == "flag"
            want = state[0, -1]
        assert obs[i] == want, (i, e)
    assert next(goals, None) is None
    kinds = torch.tensor([e["kind"] in ("q", "qd", "cos_q", "sin_q") for e in layout])
    assert torch.equal(kinds, task.measured_mask)


def test_action_layout_names_the_actuated_joints():
    assert [(e["joint"], e["unit"]) for e in make_task("cartpole_swingup").action_layout()] == [
        ("slider_to_cart", "N")
    ]
    assert [e["name"] for e in make_task("hopper_hop").action_layout()] == ["tau[hip]", "tau[knee]"]
    kuka = make_task("kuka5_reach").action_layout()
    assert [e["joint"][-1] for e in kuka] == ["1", "2", "4", "5", "6"]
    assert {e["unit"] for e in kuka} == {"N m"}
