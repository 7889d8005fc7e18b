import pybullet as p
import pytest
import torch

from torchrl_veronica.systems import (
    KUKA_ACTIVE_JOINTS,
    CartPole,
    GraspSwitchedDynamics,
    KukaIiwa,
)


@pytest.mark.parametrize("dof", [3, 5, 7])
def test_kuka_active_joints_and_bullet_indices(dof, bullet):
    k = KukaIiwa(dof)
    assert k.state_dim == 2 * dof and k.control_dim == dof
    expected = {3: [2, 4, 6], 5: [1, 2, 4, 5, 6], 7: [1, 2, 3, 4, 5, 6, 7]}[dof]
    assert list(KUKA_ACTIVE_JOINTS[dof]) == expected
    assert k.model.joint_names == [f"lbr_iiwa_joint_{j}" for j in expected]
    with bullet.robot(k.urdf_path) as (cid, rid, nj):
        names = [p.getJointInfo(rid, j, physicsClientId=cid)[1].decode() for j in range(nj)]
    assert [names[j] for j in k.joint_indices] == k.model.joint_names
    assert k.locked_positions == {j - 1: 0.0 for j in range(1, 8) if j not in expected}
    assert k.ee_link == "lbr_iiwa_link_7"
    assert k.ee_link in k.model.link_names


def test_cartpole_preset(bullet):
    cp = CartPole(dt=0.05, force_limit=20.0)
    assert (cp.state_dim, cp.control_dim, cp.dt) == (4, 1, 0.05)
    assert cp.joint_indices == [0, 1] and cp.locked_positions == {}
    assert cp.model.joint_names == ["slider_to_cart", "cart_to_pole"]
    # the pole's link frame is at the cart; its tip (COM at 0.5 m) points up at angle 0
    x = torch.zeros(4, dtype=torch.float64)
    top = cp.double().model.link_position(x[:2], "pole")
    torch.testing.assert_close(top, torch.zeros(3, dtype=torch.float64))


def test_bad_presets_raise():
    with pytest.raises(ValueError, match=r"dof must be one of \[3, 5, 7\], got 4"):
        KukaIiwa(4)
    with pytest.raises(ValueError, match="payload_mass"):
        KukaIiwa(3, payload_mass=-5.0)
    with pytest.raises(ValueError, match="force_limit"):
        CartPole(force_limit=0.0)


def test_grasp_switched_selects_per_sample_and_carries_the_flag():
    free, loaded = KukaIiwa(3).double(), KukaIiwa(3, payload_mass=5.0).double()
    dyn = GraspSwitchedDynamics(free, loaded)
    assert (dyn.state_dim, dyn.control_dim) == (7, 3)
    g = torch.Generator().manual_seed(0)
    xs = torch.rand(6, 6, generator=g, dtype=torch.float64) - 0.5
    flag = torch.tensor([0.0, 1.0, 0.0, 1.0, 1.0, 0.0], dtype=torch.float64)
    u = torch.rand(6, 3, generator=g, dtype=torch.float64) * 10
    x = torch.cat([xs, flag[:, None]], -1)
    out = dyn.step(x, u)
    torch.testing.assert_close(out[:, -1], flag)
    for i in range(6):
        ref = (loaded if flag[i] else free).step(xs[i], u[i])
        torch.testing.assert_close(out[i, :-1], ref)
    # the payload matters: free and loaded steps differ
    assert (free.step(xs, u) - loaded.step(xs, u)).abs().max() > 1e-4
    # Jacobians: central differences in (q, q̇, u); the flag's row is e_flag
    fx, fu = dyn.linearize(x, u)
    h = 1e-6
    for j in range(6):
        e = torch.zeros(7, dtype=torch.float64)
        e[j] = h
        torch.testing.assert_close(
            fx[..., j], (dyn.step(x + e, u) - dyn.step(x - e, u)) / (2 * h), rtol=1e-6, atol=1e-7
        )
    torch.testing.assert_close(fx[:, -1], torch.eye(7, dtype=torch.float64)[-1].expand(6, 7))
    torch.testing.assert_close(fx[:, :-1, -1], torch.zeros(6, 6, dtype=torch.float64))
    for j in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[j] = h
        torch.testing.assert_close(
            fu[..., j], (dyn.step(x, u + e) - dyn.step(x, u - e)) / (2 * h), rtol=1e-6, atol=1e-7
        )
    # differentiable through torch.where
    xr = x.clone().requires_grad_(True)
    dyn.step(xr, u).sum().backward()
    assert torch.isfinite(xr.grad).all() and xr.grad[:, :-1].abs().sum() > 0


def test_grasp_switched_bad_input():
    with pytest.raises(ValueError, match="equal state/control dims"):
        GraspSwitchedDynamics(KukaIiwa(3), KukaIiwa(5))
    with pytest.raises(ValueError, match="share dt"):
        GraspSwitchedDynamics(KukaIiwa(3, dt=0.01), KukaIiwa(3, dt=0.02))
    with pytest.raises(ValueError, match="free must be a Dynamics"):
        GraspSwitchedDynamics(object(), KukaIiwa(3))
    with pytest.raises(ValueError, match="state must have last dim 7"):
        GraspSwitchedDynamics(KukaIiwa(3), KukaIiwa(3, payload_mass=1.0)).step(
            torch.zeros(6), torch.zeros(3)
        )
