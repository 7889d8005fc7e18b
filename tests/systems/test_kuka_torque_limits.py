"""The iiwa's torque limits: the URDF's ±300 N m or the real iiwa 14's (KUKA's data sheet),
per active joint; PyBullet is driven inside the same box (a torque past the limit moves the
arm exactly as the limit does)."""

import pytest
import torch
from torchrl.envs.utils import step_mdp

from torchrl_veronica.envs import BulletTaskEnv
from torchrl_veronica.systems.kuka import IIWA14_TORQUE_LIMITS, KukaIiwa
from torchrl_veronica.tasks import make_task


@pytest.mark.parametrize(
    ("dof", "want"),
    [(3, [320, 176, 40]), (5, [320, 320, 176, 110, 40]), (7, [320, 320, 176, 176, 110, 40, 40])],
)
def test_iiwa14_limits_per_active_joint(dof, want):
    arm = KukaIiwa(dof, torque_limits="iiwa14")
    assert arm.control_high.tolist() == want and arm.control_low.tolist() == [-v for v in want]
    assert KukaIiwa(dof).control_high.tolist() == [300.0] * dof  # the URDF's
    assert IIWA14_TORQUE_LIMITS == (320, 320, 176, 176, 110, 40, 40)


def test_tasks_take_the_limits_and_bad_values_are_named():
    pp = make_task("kuka_pick_place", torque_limits="iiwa14")
    assert pp.control_high.tolist() == [320, 176, 40]
    assert make_task("kuka3_reach", torque_limits=[10, 20, 30]).control_high.tolist() == [
        10,
        20,
        30,
    ]
    for bad in ("real", [1, 2], [1, 2, -3], [1, 2, float("inf")]):
        with pytest.raises(ValueError, match=r"torque_limits must be one of \['urdf', 'iiwa14'\]"):
            make_task("kuka_pick_place", torque_limits=bad)


def test_pybullet_applies_the_clipped_torque():
    task = make_task("kuka_pick_place", torque_limits="iiwa14", horizon=10)
    init = task.sample(2, generator=torch.Generator().manual_seed(0))
    runs = []
    for u in ([500.0, -500.0, 90.0], [320.0, -176.0, 40.0], [300.0, -170.0, 35.0]):
        env = BulletTaskEnv(task, 2)
        td = env.reset(init.clone())
        for _ in range(5):
            td["action"] = torch.tensor(u, dtype=torch.float64).expand(2, 3).clone()
            td = step_mdp(env.step(td))
        runs.append(td["state"].clone())
        env.close()
    torch.testing.assert_close(runs[0], runs[1], rtol=0, atol=1e-12)  # clipped to the box
    assert (runs[1] - runs[2]).abs().max() > 1e-3  # inside the box torques still matter
