"""``BulletTaskEnv(kuka_pick_place, mass_offset=...)``: the model mismatch changes the robot's
links only; the grasped object keeps its mass (5 kg, inertia-free), as PyBullet reports it
(``getDynamicsInfo``) and as the simulated motion shows: that of a torch model of the lighter
arm holding the whole object."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pybullet as p
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from torchrl_veronica.envs import BulletTaskEnv
from torchrl_veronica.systems import PAYLOAD_LINK_NAME
from torchrl_veronica.tasks import make_task

PAYLOAD = 5.0


@pytest.fixture(scope="module")
def task():
    task = make_task("kuka_pick_place", horizon=5)
    task.dynamics.double()
    return task


def _mismatched_arm(task, offset: float, payload: float, tmp_path):
    """Torch twin of the simulated arm: the URDF with every link's ``<mass>`` moved by
    ``offset`` (edited here, inertias kept), the object as a ``payload`` kg point mass."""
    from torchrl_veronica.systems import RigidBodyDynamics, RigidBodyModel

    tree = ET.parse(task.bullet.urdf_path)
    for mass in tree.getroot().findall("link/inertial/mass"):
        mass.set("value", repr(float(mass.get("value")) + offset))
    path = tmp_path / f"iiwa_{offset}_{payload}.urdf"
    tree.write(path)
    model = RigidBodyModel.from_urdf(
        str(path),
        active_joints=["lbr_iiwa_joint_2", "lbr_iiwa_joint_4", "lbr_iiwa_joint_6"],
        payload_mass=payload,
        payload_link="lbr_iiwa_link_7",
        payload_offset=(0.0, 0.0, 0.0),
    )
    return RigidBodyDynamics(model, task.dt).double()


@pytest.mark.parametrize("offset", [0.0, -0.25, 0.5])
def test_mass_offset_leaves_the_payload_unchanged(task, offset, tmp_path):
    env = BulletTaskEnv(task, 2, mass_offset=offset)
    try:
        names = ["base", *env._link_names(env._bodies[0])]
        payload = names.index(PAYLOAD_LINK_NAME)
        urdf_mass = {
            link.get("name"): float(link.find("inertial/mass").get("value"))
            for link in ET.parse(task.bullet.urdf_path).getroot().findall("link")
        }
        robot = [f"lbr_iiwa_link_{k}" for k in range(1, 8)]
        state = task.sample(2, generator=torch.Generator().manual_seed(1))["state"].double()
        for flag in (1.0, 0.0, 1.0):  # grasp, release, grasp again (mass switched each time)
            state[:, 6] = flag
            goal = torch.zeros(2, 3, dtype=torch.float64)
            td = env.reset(TensorDict(state=state.clone(), goal=goal, batch_size=[2]))
            for k in range(2):
                masses = env.link_masses(k)
                assert masses[payload] == (PAYLOAD if flag else 0.0)
                info = p.getDynamicsInfo(env._bodies[k], payload - 1, physicsClientId=env._client)
                assert tuple(info[2]) == (0.0, 0.0, 0.0)  # point mass
                sim_robot = [masses[names.index(n)] for n in robot]
                assert sim_robot == pytest.approx([urdf_mass[n] + offset for n in robot], abs=1e-12)
            # the simulated arm moves as the lighter arm holding the whole 5 kg (or nothing)
            twin = _mismatched_arm(task, offset, PAYLOAD * flag, tmp_path)
            x = state[:, :6].clone()
            u = task.dynamics.loaded.model.gravity_torques(x[:, :3])  # nominal holding torques
            for _ in range(10):
                td["action"] = u
                td = step_mdp(env.step(td))
                x = twin.step(x, u)
            assert float((td["state"][:, :6] - x).abs().max()) < 1e-9
            assert torch.equal(td["state"][:, 6], state[:, 6])
            if offset != 0.0:  # the holding torques of the nominal loaded arm do not hold it
                assert float((x - state[:, :6]).abs().max()) > 1e-3
    finally:
        env.close()
