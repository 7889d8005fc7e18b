"""The batch-size-dependent code paths of ``RigidBodyModel`` (stacked vs per-body spatial pass,
LAPACK vs column Cholesky) against PyBullet, including a branching tree with a prismatic joint."""

import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import torch
from test_rigid_body_model import _tree_urdf

from torchrl_veronica.systems import KukaIiwa, RigidBodyModel

DATA = pybullet_data.getDataPath()
KUKA = os.path.join(DATA, "kuka_iiwa", "model.urdf")
CARTPOLE = os.path.join(DATA, "cartpole.urdf")


def _pybullet_reference(bullet, urdf, q, qd, qdd):
    with bullet.robot(urdf) as (cid, rid, _):
        h = [p.calculateMassMatrix(rid, a.tolist(), physicsClientId=cid) for a in q]
        tau = [
            p.calculateInverseDynamics(rid, a.tolist(), b.tolist(), c.tolist(), physicsClientId=cid)
            for a, b, c in zip(q, qd, qdd, strict=True)
        ]
        bias = [
            p.calculateInverseDynamics(
                rid, a.tolist(), b.tolist(), [0.0] * len(a), physicsClientId=cid
            )
            for a, b in zip(q, qd, strict=True)
        ]
    return (torch.tensor(np.array(x)) for x in (h, tau, bias))


@pytest.mark.parametrize("urdf", [KUKA, CARTPOLE, "tree"], ids=["kuka7", "cartpole", "tree"])
@pytest.mark.parametrize("batch", [1, 100, 300])
def test_every_batch_path_matches_pybullet(urdf, batch, bullet, tmp_path):
    if urdf == "tree":
        urdf = _tree_urdf(tmp_path)
    model = RigidBodyModel.from_urdf(urdf).double()
    rng = np.random.default_rng(batch)
    q, qd, qdd = (rng.uniform(-2.0, 2.0, (6, model.nq)) for _ in range(3))
    if model.nq == 4:
        q[:, 2] *= 0.4  # the tree's slider range
    h_ref, tau_ref, bias_ref = _pybullet_reference(bullet, urdf, q, qd, qdd)
    # the 6 reference samples at random rows of a random batch
    rows = torch.as_tensor(rng.choice(batch, size=min(6, batch), replace=False))
    n_ref = rows.numel()
    big = [torch.rand(batch, model.nq, dtype=torch.float64) * 2 - 1 for _ in range(3)]
    qt, qdt, qddt = (
        b.index_copy(0, rows, torch.tensor(a[:n_ref]))
        for b, a in zip(big, (q, qd, qdd), strict=True)
    )
    h_ref, tau_ref, bias_ref = h_ref[:n_ref], tau_ref[:n_ref], bias_ref[:n_ref]
    torch.testing.assert_close(model.mass_matrix(qt)[rows], h_ref, rtol=0, atol=1e-8)
    torch.testing.assert_close(
        model.inverse_dynamics(qt, qdt, qddt)[rows], tau_ref, rtol=0, atol=1e-8
    )
    # q̈ = H⁻¹ (τ − D q̇ − b), solved in numpy from PyBullet's H and b
    tau_in = torch.rand(batch, model.nq, dtype=torch.float64) * 10 - 5
    damp = model.joint_damping.double()
    rhs = tau_in[rows] - damp * qdt[rows] - bias_ref
    want = torch.tensor(np.linalg.solve(h_ref.numpy(), rhs.numpy()[..., None])[..., 0])
    got = model.forward_dynamics(qt, qdt, tau_in)
    torch.testing.assert_close(got[rows], want, rtol=1e-9, atol=1e-8)
    # float32 keeps ~1e-3 of the float64 answer on every path
    m32 = RigidBodyModel.from_urdf(urdf).float()
    got32 = m32.forward_dynamics(qt.float(), qdt.float(), tau_in.float())
    assert got32.dtype == torch.float32
    torch.testing.assert_close(got32.double(), got, rtol=2e-3, atol=2e-3)


@pytest.mark.parametrize("batch", [3, 300])
def test_linearize_matches_central_differences_on_both_solver_paths(batch):
    dyn = KukaIiwa(3).double()
    g = torch.Generator().manual_seed(batch)
    x = torch.rand(batch, 6, generator=g, dtype=torch.float64) * 4 - 2
    u = torch.rand(batch, 3, generator=g, dtype=torch.float64) * 40 - 20
    fx, fu = dyn.linearize(x, u)
    h = 1e-6
    fx_fd = torch.stack(
        [(dyn.step(x + h * e, u) - dyn.step(x - h * e, u)) / (2 * h) for e in torch.eye(6)], -1
    )
    fu_fd = torch.stack(
        [(dyn.step(x, u + h * e) - dyn.step(x, u - h * e)) / (2 * h) for e in torch.eye(3)], -1
    )
    torch.testing.assert_close(fx, fx_fd, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(fu, fu_fd, rtol=1e-6, atol=1e-7)
