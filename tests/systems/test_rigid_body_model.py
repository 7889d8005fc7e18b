import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import torch

from torchrl_veronica.systems import RigidBodyModel

DATA = pybullet_data.getDataPath()
KUKA = os.path.join(DATA, "kuka_iiwa", "model.urdf")
CARTPOLE = os.path.join(DATA, "cartpole.urdf")


def _random(rng, n, scale=1.0):
    return rng.uniform(-scale, scale, n)


@pytest.mark.parametrize("urdf", [KUKA, CARTPOLE], ids=["kuka7", "cartpole"])
def test_mass_matrix_and_inverse_dynamics_match_pybullet(urdf, bullet):
    model = RigidBodyModel.from_urdf(urdf).double()
    rng = np.random.default_rng(0)
    qs, qds, qdds, hs, taus = [], [], [], [], []
    with bullet.robot(urdf) as (cid, rid, _):
        for _ in range(8):
            q, qd, qdd = (_random(rng, model.nq, s) for s in (2.0, 2.0, 5.0))
            hs.append(p.calculateMassMatrix(rid, q.tolist(), physicsClientId=cid))
            taus.append(
                p.calculateInverseDynamics(
                    rid, q.tolist(), qd.tolist(), qdd.tolist(), physicsClientId=cid
                )
            )
            qs.append(q)
            qds.append(qd)
            qdds.append(qdd)
    q, qd, qdd = (torch.tensor(np.array(a)) for a in (qs, qds, qdds))
    h_ref, tau_ref = torch.tensor(np.array(hs)), torch.tensor(np.array(taus))
    torch.testing.assert_close(model.mass_matrix(q), h_ref, rtol=0, atol=1e-8)
    torch.testing.assert_close(model.inverse_dynamics(q, qd, qdd), tau_ref, rtol=0, atol=1e-8)
