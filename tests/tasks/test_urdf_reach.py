"""urdf_reach: any fixed-base arm from a URDF. Its dynamics equal PyBullet's (Franka Panda with
the mimic finger joints locked, xArm6), its task error PyBullet's forward kinematics, a short
box-DDP solve reaches the goal, and configuration errors name the problem."""

from __future__ import annotations

import os
import shutil
import warnings

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import torch
from torchrl.envs.utils import step_mdp

from torchrl_veronica.envs import BulletTaskEnv, TorchTaskEnv
from torchrl_veronica.tasks import ReachTask, make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost

PANDA = {
    "urdf": "franka_panda/panda.urdf",
    "ee_link": "panda_hand",
    "active_joints": ["panda_joint2", "panda_joint4", "panda_joint6"],
}
# xArm6: URDF damping 1.0 on a light wrist, so dt below 2 / λ_max(H⁻¹ D) ≈ 0.008 s; two of
# its links have inertias no body has (zeroed with a warning, as PyBullet does).
XARM = {"urdf": "xarm/xarm6_robot.urdf", "ee_link": "link6", "dt": 0.005}
XARM["active_joints"] = ["joint2", "joint3", "joint5"]


def _task(cfg, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        task = make_task("urdf_reach", **cfg, **kw)
    task.dynamics.double()
    return task


PANDA_LOCKED = {
    **PANDA,
    "locked_positions": {"panda_joint1": 0.5, "panda_joint5": -0.4, "panda_finger_joint1": 0.03},
}


@pytest.mark.parametrize("cfg", [PANDA, PANDA_LOCKED, XARM], ids=["panda", "panda_locked", "xarm6"])
def test_dynamics_equal_pybullet(cfg):
    """100 steps of gravity compensation plus random torques: the torch model and PyBullet
    (the simulator URDF: locked joints fixed, fingers included) agree to round-off."""
    task = _task(cfg)
    assert isinstance(task, ReachTask) and task.state_dim == 6 and task.control_dim == 3
    n = 4
    init = task.sample(n, generator=torch.Generator().manual_seed(3))
    tenv, benv = TorchTaskEnv(task, n), BulletTaskEnv(task, n)
    a, b = tenv.reset(init.clone()), benv.reset(init.clone())
    g = torch.Generator().manual_seed(4)
    errs = []
    for _ in range(100):
        q = a["state"][:, :3]
        z = torch.zeros_like(q)
        u = task.dynamics.model.inverse_dynamics(q, z, z)
        u = u + (torch.rand(q.shape, generator=g, dtype=torch.float64) * 2 - 1) * 2.0
        a["action"], b["action"] = u, u.clone()
        a, b = tenv.step(a), benv.step(b)
        errs.append(float((a["next", "state"] - b["next", "state"]).abs().max()))
        a, b = step_mdp(a), step_mdp(b)
    benv.close()
    assert errs[0] < 1e-10 and max(errs) < 1e-7, max(errs)
    assert float((a["state"] - init["state"]).abs().max()) > 0.1  # it moved


def test_panda_locked_fingers_and_pybullet_indices():
    """Unlisted joints are locked: the Panda's fingers (prismatic, one a mimic joint) and the
    other revolute joints, at PyBullet's own joint indices (read back from PyBullet)."""
    task = _task(PANDA, locked_positions={"panda_joint1": 0.3, "panda_finger_joint1": 0.02})
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(task.bullet.urdf_path, useFixedBase=True, physicsClientId=cid)
        names = [
            p.getJointInfo(body, j, physicsClientId=cid)[1].decode()
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        ]
    finally:
        p.disconnect(cid)
    assert [names[j] for j in task.bullet.joint_indices] == PANDA["active_joints"]
    locked = {names[j]: v for j, v in task.bullet.locked_positions.items()}
    assert locked == {
        "panda_joint1": 0.3,
        "panda_joint3": 0.0,
        "panda_joint5": 0.0,
        "panda_joint7": 0.0,
        "panda_finger_joint1": 0.02,
        "panda_finger_joint2": 0.0,
    }
    assert task.control_high.tolist() == [87.0, 87.0, 12.0]  # the URDF's effort limits


def test_task_error_equals_pybullet_forward_kinematics():
    task = _task(PANDA, locked_positions={"panda_joint1": 0.4, "panda_joint5": -0.3})
    info = task.bullet
    init = task.sample(5, generator=torch.Generator().manual_seed(5))
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(info.urdf_path, useFixedBase=True, physicsClientId=cid)
        nj = p.getNumJoints(body, physicsClientId=cid)
        link = [p.getJointInfo(body, j, physicsClientId=cid)[12].decode() for j in range(nj)]
        ee = link.index("panda_hand")

        def where(q):
            for j, v in info.locked_positions.items():
                p.resetJointState(body, j, v, physicsClientId=cid)
            for j, v in zip(info.joint_indices, q.tolist(), strict=True):
                p.resetJointState(body, j, v, physicsClientId=cid)
            st = p.getLinkState(body, ee, computeForwardKinematics=1, physicsClientId=cid)
            return np.array(st[4])

        want = [
            np.linalg.norm(where(s[:3]) - where(gl))
            for s, gl in zip(init["state"], init["goal"], strict=True)
        ]
    finally:
        p.disconnect(cid)
    got = task.task_error(init["state"], init["goal"]).numpy()
    assert min(want) > 0.02
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)  # PyBullet: float32 poses


@pytest.mark.slow  # 7-10 s: CI (VERONICA_SLOW=1); the README suite stays under 2 min
def test_box_ddp_reaches_the_goal():
    """Reach-and-hold (running position weight 100) from the computed-torque PD warm start:
    every problem converges and ends within 1 mm of the goal, inside the torque limits."""
    task = _task(PANDA, horizon=100, position_weight=100.0)
    init = task.sample(4, generator=torch.Generator().manual_seed(0))
    ddp = BoxDDP(
        task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), task.horizon,
        max_iterations=60, tolerance=1e-6, warm_start=task.initial_actions,
    )  # fmt: skip
    out = ddp.solve(init["state"], x_goal=task.goal_state(init["goal"]))
    err = task.task_error(out["state"][:, -1], init["goal"])
    before = task.task_error(init["state"], init["goal"])
    assert bool(out["converged"].all()) and bool((before > 0.05).all())
    assert bool((err < 1e-3).all()), err
    assert bool((out["action"].abs() <= task.control_high + 1e-9).all())


def test_urdf_paths_resolve(tmp_path, monkeypatch):
    """Absolute, relative to the current directory, then inside pybullet_data."""
    src = os.path.join(pybullet_data.getDataPath(), "franka_panda")
    shutil.copytree(src, tmp_path / "franka_panda")
    own = str(tmp_path / "franka_panda" / "panda.urdf")
    assert _task({**PANDA, "urdf": own}).bullet.urdf_path == own
    monkeypatch.chdir(tmp_path)
    assert _task(PANDA).bullet.urdf_path == own  # the current directory comes first
    monkeypatch.chdir(tmp_path / "franka_panda")
    assert _task(PANDA).bullet.urdf_path == os.path.join(src, "panda.urdf")


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"urdf": "no/such.urdf"}, r"URDF file 'no/such.urdf' not found; tried"),
        ({"ee_link": "hand"}, r"ee_link 'hand' is not a link of .*'panda_hand'"),
        ({"active_joints": ["panda_joint9"]}, r"\['panda_joint9'\] are not movable .*panda_joint7"),
        ({"active_joints": ["panda_joint2", "panda_finger_joint2"]}, "mimic"),
        ({"locked_positions": {"panda_joint2": 0.1}}, r"not locked joints .*panda_joint1"),
        ({"torque_limits": [1.0, 2.0]}, r"torque_limits must be null .* 3 positive numbers"),
        ({"goal": {"low": 0.0, "high": 0.5}}, r"goal: the box \[0, 0.5\] of joint 'panda_joint4'"),
        ({"goal_range": 3.0}, r"leaves its URDF limits"),
        ({"home": {"panda_joint2": 0.0}}, r"home: give every active joint"),
        ({"position_range": -1.0}, r"position_range must be >= 0"),
        ({"start": {"low": 0.0}}, r"start must be null or \{low: \.\.\., high: \.\.\.\}"),
    ],
)
def test_config_errors_name_the_problem(kw, match):
    with pytest.raises(ValueError, match=match):
        make_task("urdf_reach", **{**PANDA, **kw})


def test_floating_unsupported_and_unstable_urdfs_are_refused(tmp_path):
    body = '<link name="a"/><link name="b"/><joint name="j" type="{}"><parent link="a"/><child link="b"/></joint>'  # noqa: E501
    for kind, match in (("floating", "floating-base"), ("spherical", "supported types")):
        path = tmp_path / f"{kind}.urdf"
        path.write_text(f'<?xml version="1.0"?><robot name="r">{body.format(kind)}</robot>')
        with pytest.raises(ValueError, match=match):
            make_task("urdf_reach", urdf=str(path), ee_link="b")
    with pytest.raises(ValueError, match=r"dt = 0.01 s is unstable .* dt ≈ 0.008"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            make_task("urdf_reach", **{**XARM, "dt": 0.01})


def test_recipe_relative_urdf_resolves_beside_the_recipe(tmp_path, monkeypatch):
    """A recipe's relative ``urdf`` names the file beside the recipe (written absolute into
    the resolved config, so the run folder's config.yaml finds it from anywhere); a path not
    beside it is left to the task (pybullet_data here)."""
    from torchrl_veronica.config import dump_config, load_config

    robots = tmp_path / "recipes" / "robots"
    shutil.copytree(os.path.join(pybullet_data.getDataPath(), "franka_panda"), robots / "panda")
    recipe = tmp_path / "recipes" / "arm.yaml"
    opts = ", ".join(f"{k}: {v}" for k, v in {**PANDA, "urdf": "robots/panda/panda.urdf"}.items())
    recipe.write_text(f"task: {{name: urdf_reach, options: {{{opts}}}}}\n")
    monkeypatch.chdir(tmp_path)
    cfg = load_config(recipe)
    assert cfg.task.options["urdf"] == str(robots / "panda" / "panda.urdf")
    dump_config(cfg, tmp_path / "run" / "config.yaml")
    again = load_config(tmp_path / "run" / "config.yaml")
    assert again.task.options["urdf"] == cfg.task.options["urdf"]
    recipe.write_text(recipe.read_text().replace("robots/panda/", "franka_panda/"))
    assert load_config(recipe).task.options["urdf"] == "franka_panda/panda.urdf"
