import math
import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import torch
from torch.func import jacrev

from torchrl_veronica.systems import KukaIiwa, RigidBodyModel, rnea_derivatives

DATA = pybullet_data.getDataPath()
KUKA = os.path.join(DATA, "kuka_iiwa", "model.urdf")
CARTPOLE = os.path.join(DATA, "cartpole.urdf")


def _samples(rng, n, nq):
    q = rng.uniform(-2.0, 2.0, (n, nq))
    qd = rng.uniform(-2.0, 2.0, (n, nq))
    qdd = rng.uniform(-5.0, 5.0, (n, nq))
    return q, qd, qdd


@pytest.mark.parametrize("urdf", [KUKA, CARTPOLE], ids=["kuka7", "cartpole"])
def test_mass_matrix_and_inverse_dynamics_match_pybullet(urdf, bullet):
    model = RigidBodyModel.from_urdf(urdf).double()
    q, qd, qdd = _samples(np.random.default_rng(0), 8, model.nq)
    with bullet.robot(urdf) as (cid, rid, _):
        h_ref = [p.calculateMassMatrix(rid, qi.tolist(), physicsClientId=cid) for qi in q]
        tau_ref = [
            p.calculateInverseDynamics(rid, a.tolist(), b.tolist(), c.tolist(), physicsClientId=cid)
            for a, b, c in zip(q, qd, qdd, strict=True)
        ]
    q, qd, qdd = (torch.tensor(a) for a in (q, qd, qdd))
    h_ref, tau_ref = torch.tensor(np.array(h_ref)), torch.tensor(np.array(tau_ref))
    torch.testing.assert_close(model.mass_matrix(q), h_ref, rtol=0, atol=1e-8)
    torch.testing.assert_close(model.inverse_dynamics(q, qd, qdd), tau_ref, rtol=0, atol=1e-8)
    # bias forces = RNEA with zero acceleration; the dynamics identity H q̈ + b = τ
    b = model.bias_forces(q, qd)
    hq = (model.mass_matrix(q) @ qdd.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(hq + b, tau_ref, rtol=0, atol=1e-8)


def test_forward_kinematics_matches_pybullet_link_state(bullet):
    model = RigidBodyModel.from_urdf(KUKA).double()
    q = np.random.default_rng(1).uniform(-2.0, 2.0, (5, 7))
    with bullet.robot(KUKA) as (cid, rid, nj):
        names = [p.getJointInfo(rid, j, physicsClientId=cid)[12].decode() for j in range(nj)]
        ref = []
        for qi in q:
            bullet.set_state(cid, rid, range(7), qi, np.zeros(7))
            ref.append(
                [
                    p.getLinkState(rid, j, computeForwardKinematics=True, physicsClientId=cid)[4]
                    for j in range(nj)
                ]
            )
    ref = torch.tensor(np.array(ref))
    got = torch.stack([model.link_position(torch.tensor(q), n) for n in names], 1)
    # PyBullet reports link frames to ~1e-7 only (its link-state path loses precision)
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-6)
    assert names[-1] == "lbr_iiwa_link_7"
    # the base link sits at the world origin
    torch.testing.assert_close(
        model.link_position(torch.tensor(q), "lbr_iiwa_link_0"),
        torch.zeros(5, 3, dtype=torch.float64),
    )


def test_link_pose_of_prismatic_only_bodies_is_batched_and_matches_pybullet(bullet):
    """The cart-pole's cart sits behind the prismatic slider only (its world rotation does not
    depend on q): batched queries ``[2, 3, nq]`` once failed there; both links against PyBullet."""
    model = RigidBodyModel.from_urdf(CARTPOLE).double()
    q = np.random.default_rng(3).uniform(-1.5, 1.5, (6, 2))
    with bullet.robot(CARTPOLE) as (cid, rid, nj):
        names = [p.getJointInfo(rid, j, physicsClientId=cid)[12].decode() for j in range(nj)]
        ref_pos, ref_rot = [], []
        for qi in q:
            bullet.set_state(cid, rid, range(nj), qi, np.zeros(nj))
            states = [
                p.getLinkState(rid, j, computeForwardKinematics=True, physicsClientId=cid)
                for j in range(nj)
            ]
            ref_pos.append([s[4] for s in states])
            ref_rot.append([np.reshape(p.getMatrixFromQuaternion(s[5]), (3, 3)) for s in states])
    qt = torch.tensor(q).reshape(2, 3, 2)
    for k, name in enumerate(names):
        rot, pos = model.link_pose(qt, name)
        assert rot.shape == (2, 3, 3, 3) and pos.shape == (2, 3, 3)
        ref_p = torch.tensor(np.array(ref_pos))[:, k].reshape(2, 3, 3)
        ref_r = torch.tensor(np.array(ref_rot))[:, k].reshape(2, 3, 3, 3)
        torch.testing.assert_close(pos, ref_p, rtol=0, atol=1e-6)
        torch.testing.assert_close(rot, ref_r, rtol=0, atol=1e-6)
    assert names == ["cart", "pole"]


def test_forward_dynamics_solves_the_equations_of_motion():
    model = RigidBodyModel.from_urdf(KUKA).double()
    q, qd, tau = (torch.tensor(a) for a in _samples(np.random.default_rng(2), 6, 7))
    qdd = model.forward_dynamics(q, qd, tau)
    lhs = model.inverse_dynamics(q, qd, qdd) + model.joint_damping * qd
    torch.testing.assert_close(lhs, tau, rtol=0, atol=1e-9)
    # numpy reference: solve H q̈ = τ − D q̇ − b directly
    h = model.mass_matrix(q).numpy()
    rhs = (tau - 0.5 * qd - model.bias_forces(q, qd)).numpy()
    torch.testing.assert_close(qdd, torch.tensor(np.linalg.solve(h, rhs[..., None])[..., 0]))


def test_urdf_data_is_read():
    model = RigidBodyModel.from_urdf(KUKA)
    assert model.nq == 7 and model.joint_types == ["revolute"] * 7
    assert model.pybullet_joint_indices == list(range(7))
    torch.testing.assert_close(model.joint_damping, torch.full((7,), 0.5, dtype=torch.float64))
    torch.testing.assert_close(model.effort_limits, torch.full((7,), 300.0, dtype=torch.float64))
    torch.testing.assert_close(model.mass.sum(), torch.tensor(17.5, dtype=torch.float64))
    cp = RigidBodyModel.from_urdf(CARTPOLE)
    assert cp.joint_types == ["prismatic", "revolute"]
    assert cp.effort_limits[0] == 1000.0 and math.isinf(cp.effort_limits[1])


def test_locked_joints_are_the_sub_block_of_the_full_model():
    full = RigidBodyModel.from_urdf(KUKA).double()
    locked = {0: 0.3, 2: -0.7, 4: 1.1, 6: 0.4}
    red = RigidBodyModel.from_urdf(KUKA, active_joints=[1, 3, 5], locked_positions=locked).double()
    assert red.nq == 3 and red.pybullet_joint_indices == [1, 3, 5]
    rng = np.random.default_rng(3)
    q3, qd3, qdd3 = (torch.tensor(a) for a in _samples(rng, 6, 3))
    idx = [1, 3, 5]

    def embed(v, fill):
        out = torch.tensor([fill.get(j, 0.0) for j in range(7)], dtype=torch.float64)
        return out.expand(v.shape[0], 7).index_copy(1, torch.tensor(idx), v)

    q7 = embed(q3, locked)
    qd7, qdd7 = embed(qd3, {}), embed(qdd3, {})
    torch.testing.assert_close(red.mass_matrix(q3), full.mass_matrix(q7)[:, idx][:, :, idx])
    torch.testing.assert_close(
        red.inverse_dynamics(q3, qd3, qdd3), full.inverse_dynamics(q7, qd7, qdd7)[:, idx]
    )
    torch.testing.assert_close(
        red.link_position(q3, "lbr_iiwa_link_7"), full.link_position(q7, "lbr_iiwa_link_7")
    )
    # the preset: joints 2, 4, 6 active, others locked at 0
    k3 = KukaIiwa(3).model.double()
    torch.testing.assert_close(
        k3.mass_matrix(q3), full.mass_matrix(embed(q3, {}))[:, idx][:, :, idx]
    )


def test_payload_changes_gravity_torque_by_m_g_lever():
    mass, g, theta = 5.0, 9.81, 0.6
    free, loaded = KukaIiwa(3).model.double(), KukaIiwa(3, payload_mass=mass).model.double()
    q = torch.tensor([theta, 0.0, 0.0], dtype=torch.float64)
    dtau = loaded.gravity_torques(q) - free.gravity_torques(q)
    # straight arm tilted by theta about joint 2; flange (link 7 origin) distances along the arm
    # from joints 2, 4, 6: sums of the URDF joint offsets
    levers = torch.tensor(
        [0.2045 + 0.2155 + 0.1845 + 0.2155 + 0.081, 0.1845 + 0.2155 + 0.081, 0.081],
        dtype=torch.float64,
    )
    torch.testing.assert_close(
        dtau.abs(), mass * g * levers * math.sin(theta), rtol=1e-9, atol=1e-9
    )
    # upright arm: the payload is on every axis' vertical, no torque
    torch.testing.assert_close(
        loaded.gravity_torques(torch.zeros(3, dtype=torch.float64)),
        free.gravity_torques(torch.zeros(3, dtype=torch.float64)),
    )
    # a point mass held at the flange adds m |r|² about joint 2 (r = distance to the axis)
    r2 = (levers[0] * math.sin(theta)) ** 2 + (levers[0] * math.cos(theta)) ** 2
    dh = loaded.mass_matrix(q)[0, 0] - free.mass_matrix(q)[0, 0]
    torch.testing.assert_close(dh, mass * r2, rtol=1e-9, atol=1e-9)


def test_float32_and_jacrev_through_forward_dynamics():
    model = RigidBodyModel.from_urdf(KUKA).double()
    q, qd, tau = (torch.tensor(a) for a in _samples(np.random.default_rng(4), 3, 7))
    ref = model.forward_dynamics(q, qd, tau)
    m32 = RigidBodyModel.from_urdf(KUKA).float()
    got = m32.forward_dynamics(q.float(), qd.float(), tau.float())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), ref, rtol=1e-3, atol=1e-3)
    # float32 inputs are served in float32; a float32 round trip keeps float64 precision
    assert RigidBodyModel.from_urdf(KUKA).mass_matrix(q.float()).dtype == torch.float32
    torch.testing.assert_close(m32.double().forward_dynamics(q, qd, tau), ref, rtol=0, atol=1e-12)
    jac = jacrev(model.forward_dynamics, argnums=0)(q[0], qd[0], tau[0])
    h = 1e-6
    eye = torch.eye(7, dtype=torch.float64)
    fd = torch.stack(
        [
            (
                model.forward_dynamics(q[0] + h * e, qd[0], tau[0])
                - model.forward_dynamics(q[0] - h * e, qd[0], tau[0])
            )
            / (2 * h)
            for e in eye
        ],
        -1,
    )
    torch.testing.assert_close(jac, fd, rtol=1e-6, atol=1e-6)


def test_any_leading_batch_shape():
    model = RigidBodyModel.from_urdf(KUKA).double()
    q, qd, tau = (torch.randn(2, 3, 7, dtype=torch.float64) for _ in range(3))
    out = model.forward_dynamics(q, qd, tau)
    assert out.shape == (2, 3, 7)
    torch.testing.assert_close(out[1, 2], model.forward_dynamics(q[1, 2], qd[1, 2], tau[1, 2]))
    assert model.mass_matrix(q).shape == (2, 3, 7, 7)
    assert model.link_position(q, "lbr_iiwa_link_7").shape == (2, 3, 3)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    model = RigidBodyModel.from_urdf(KUKA).double()
    q, qd, tau = (torch.randn(16, 7, dtype=torch.float64) for _ in range(3))
    got = model.to("cuda").forward_dynamics(q.cuda(), qd.cuda(), tau.cuda()).cpu()
    torch.testing.assert_close(got, model.cpu().forward_dynamics(q, qd, tau))


def test_bad_input_raises():
    model = RigidBodyModel.from_urdf(KUKA)
    with pytest.raises(ValueError, match="unknown link 'nope'"):
        model.link_position(torch.zeros(7), "nope")
    with pytest.raises(ValueError, match="last dim nq=7"):
        model.mass_matrix(torch.zeros(4, 6))
    with pytest.raises(ValueError, match="qd must have last dim"):
        model.inverse_dynamics(torch.zeros(7), torch.zeros(3), torch.zeros(7))
    with pytest.raises(ValueError, match="not a movable joint"):
        RigidBodyModel.from_urdf(KUKA, active_joints=["lbr_iiwa_joint_9"])
    with pytest.raises(ValueError, match="out of range"):
        RigidBodyModel.from_urdf(KUKA, active_joints=[7])
    with pytest.raises(ValueError, match="both active and locked"):
        RigidBodyModel.from_urdf(KUKA, active_joints=[0], locked_positions={0: 1.0})
    with pytest.raises(ValueError, match="payload_mass"):
        RigidBodyModel.from_urdf(KUKA, payload_mass=-1.0)
    with pytest.raises(ValueError, match="payload_link"):
        RigidBodyModel.from_urdf(KUKA, payload_mass=1.0, payload_link="hand")
    with pytest.raises(ValueError, match="does not exist"):
        RigidBodyModel.from_urdf("/no/such.urdf")
    with pytest.raises(ValueError, match="joint_damping"):
        RigidBodyModel.from_urdf(KUKA, joint_damping=[0.1, 0.2])


@pytest.mark.crocoddyl
def test_rnea_and_mass_matrix_match_pinocchio():
    pin = pytest.importorskip("pinocchio")
    pm = pin.buildModelFromUrdf(KUKA)
    pdata = pm.createData()
    model = RigidBodyModel.from_urdf(KUKA).double()
    q, qd, qdd = _samples(np.random.default_rng(5), 8, 7)
    tau_ref = np.stack(
        [pin.rnea(pm, pdata, a, b, c).copy() for a, b, c in zip(q, qd, qdd, strict=True)]
    )
    h_ref = []
    for qi in q:
        h = pin.crba(pm, pdata, qi).copy()
        h_ref.append(np.triu(h) + np.triu(h, 1).T)
    qt, qdt, qddt = (torch.tensor(a) for a in (q, qd, qdd))
    torch.testing.assert_close(
        model.inverse_dynamics(qt, qdt, qddt), torch.tensor(tau_ref), rtol=0, atol=1e-8
    )
    torch.testing.assert_close(
        model.mass_matrix(qt), torch.tensor(np.array(h_ref)), rtol=0, atol=1e-8
    )
    # locked joints against Pinocchio's reduced model (joint ids are 1-based, 0 = universe)
    locked = {0: 0.3, 2: -0.7, 4: 1.1, 6: 0.4}
    q_ref = np.zeros(7)
    for j, v in locked.items():
        q_ref[j] = v
    rm = pin.buildReducedModel(pm, [j + 1 for j in locked], q_ref)
    rdata = rm.createData()
    red = RigidBodyModel.from_urdf(KUKA, active_joints=[1, 3, 5], locked_positions=locked).double()
    q3, qd3, qdd3 = _samples(np.random.default_rng(6), 4, 3)
    ref = np.stack(
        [pin.rnea(rm, rdata, a, b, c).copy() for a, b, c in zip(q3, qd3, qdd3, strict=True)]
    )
    got = red.inverse_dynamics(torch.tensor(q3), torch.tensor(qd3), torch.tensor(qdd3))
    torch.testing.assert_close(got, torch.tensor(ref), rtol=0, atol=1e-8)


@pytest.mark.parametrize("urdf", [KUKA, CARTPOLE], ids=["kuka7", "cartpole"])
def test_inverse_dynamics_derivatives_match_central_differences(urdf):
    model = RigidBodyModel.from_urdf(urdf).double()
    q, qd, qdd = (torch.tensor(a) for a in _samples(np.random.default_rng(7), 4, model.nq))
    d_q, d_qd = model.inverse_dynamics_derivatives(q, qd, qdd)
    h = 1e-6
    eye = torch.eye(model.nq, dtype=torch.float64)

    def fd(fn):
        return torch.stack([(fn(h * e) - fn(-h * e)) / (2 * h) for e in eye], -1)

    ref_q = fd(lambda e: model.inverse_dynamics(q + e, qd, qdd))
    ref_qd = fd(lambda e: model.inverse_dynamics(q, qd + e, qdd))
    torch.testing.assert_close(d_q, ref_q, rtol=1e-7, atol=1e-7)
    torch.testing.assert_close(d_qd, ref_qd, rtol=1e-7, atol=1e-7)


def test_inverse_dynamics_derivatives_with_locked_joints_and_payload():
    model = RigidBodyModel.from_urdf(
        KUKA,
        active_joints=[0, 1, 3, 4, 5],
        locked_positions={2: 0.4, 6: -0.3},
        payload_mass=5.0,
        payload_link="lbr_iiwa_link_7",
        payload_offset=(0.0, 0.05, 0.1),
    ).double()
    q, qd, qdd = (torch.tensor(a) for a in _samples(np.random.default_rng(8), 3, 5))
    d_q, d_qd = model.inverse_dynamics_derivatives(q, qd, qdd)
    h = 1e-6
    eye = torch.eye(5, dtype=torch.float64)
    ref_q = torch.stack(
        [
            (
                model.inverse_dynamics(q + h * e, qd, qdd)
                - model.inverse_dynamics(q - h * e, qd, qdd)
            )
            / (2 * h)
            for e in eye
        ],
        -1,
    )
    torch.testing.assert_close(d_q, ref_q, rtol=1e-7, atol=1e-7)
    assert d_qd.shape == (3, 5, 5)


@pytest.mark.crocoddyl
def test_inverse_dynamics_derivatives_match_pinocchio():
    pin = pytest.importorskip("pinocchio")
    pm = pin.buildModelFromUrdf(KUKA)
    pdata = pm.createData()
    model = RigidBodyModel.from_urdf(KUKA).double()
    q, qd, qdd = _samples(np.random.default_rng(9), 4, 7)
    ref_q, ref_v = [], []
    for a, b, c in zip(q, qd, qdd, strict=True):
        dq, dv, _ = pin.computeRNEADerivatives(pm, pdata, a, b, c)
        ref_q.append(np.array(dq))
        ref_v.append(np.array(dv))
    d_q, d_qd = model.inverse_dynamics_derivatives(*(torch.tensor(a) for a in (q, qd, qdd)))
    torch.testing.assert_close(d_q, torch.tensor(np.array(ref_q)), rtol=0, atol=1e-8)
    torch.testing.assert_close(d_qd, torch.tensor(np.array(ref_v)), rtol=0, atol=1e-8)


_TREE_URDF = """<?xml version="1.0"?>
<robot name="tree">
  <link name="base"><inertial><mass value="0"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  {links}
  <joint name="j_a" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 0 0"/><axis xyz="0 0 1"/>
    <limit effort="50" lower="-3" upper="3" velocity="10"/><dynamics damping="0.2"/></joint>
  <joint name="j_b" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0 0.3 0.1" rpy="0 0.5 0.2"/><axis xyz="0 1 0"/>
    <limit effort="50" lower="-3" upper="3" velocity="10"/></joint>
  <joint name="j_fix" type="fixed"><parent link="b"/><child link="b_tip"/>
    <origin xyz="0.2 0 0" rpy="0.1 0.2 0.3"/></joint>
  <joint name="j_c" type="prismatic"><parent link="base"/><child link="c"/>
    <origin xyz="-0.2 0 0.1" rpy="0 0 0.7"/><axis xyz="1 0 0"/>
    <limit effort="50" lower="-1" upper="1" velocity="10"/></joint>
  <joint name="j_d" type="revolute"><parent link="c"/><child link="d"/>
    <origin xyz="0 0 0.25" rpy="0.4 -0.3 0"/><axis xyz="0.6 0 0.8"/>
    <limit effort="50" lower="-3" upper="3" velocity="10"/></joint>
</robot>
"""


def _tree_urdf(tmp_path):
    links = []
    for k, name in enumerate(["a", "b", "b_tip", "c", "d"]):
        links.append(
            f'<link name="{name}"><inertial><origin xyz="{0.05 * k} {0.1 - 0.03 * k} 0.07" '
            f'rpy="{0.1 * k} 0.2 {-0.1 * k}"/><mass value="{1.0 + 0.5 * k}"/>'
            f'<inertia ixx="{0.02 + 0.01 * k}" ixy="0.001" ixz="-0.002" iyy="{0.03 + 0.005 * k}" '
            f'iyz="0.0015" izz="{0.025 + 0.002 * k}"/></inertial></link>'
        )
    path = tmp_path / "tree.urdf"
    path.write_text(_TREE_URDF.format(links="\n  ".join(links)))
    return str(path)


def test_branching_tree_matches_pybullet_and_finite_differences(tmp_path, bullet):
    """A non-chain tree (two branches, a fixed joint, a prismatic joint, a skew axis)."""
    urdf = _tree_urdf(tmp_path)
    model = RigidBodyModel.from_urdf(urdf).double()
    assert model.joint_names == ["j_a", "j_b", "j_c", "j_d"]
    assert model.parents == [-1, 0, -1, 2]
    q, qd, qdd = _samples(np.random.default_rng(10), 5, 4)
    q[:, 2] *= 0.4  # inside the slider's range
    with bullet.robot(urdf) as (cid, rid, nj):
        names = [p.getJointInfo(rid, j, physicsClientId=cid)[1].decode() for j in range(nj)]
        h_ref = [p.calculateMassMatrix(rid, a.tolist(), physicsClientId=cid) for a in q]
        tau_ref = [
            p.calculateInverseDynamics(rid, a.tolist(), b.tolist(), c.tolist(), physicsClientId=cid)
            for a, b, c in zip(q, qd, qdd, strict=True)
        ]
        bullet.set_state(cid, rid, model.pybullet_joint_indices, q[0], np.zeros(4))
        tip = p.getLinkState(
            rid, names.index("j_fix"), computeForwardKinematics=True, physicsClientId=cid
        )[4]
    assert [names[j] for j in model.pybullet_joint_indices] == model.joint_names
    qt, qdt, qddt = (torch.tensor(a) for a in (q, qd, qdd))
    torch.testing.assert_close(
        model.mass_matrix(qt), torch.tensor(np.array(h_ref)), rtol=0, atol=1e-8
    )
    torch.testing.assert_close(
        model.inverse_dynamics(qt, qdt, qddt), torch.tensor(np.array(tau_ref)), rtol=0, atol=1e-8
    )
    torch.testing.assert_close(
        model.link_position(qt[0], "b_tip"),
        torch.tensor(tip, dtype=torch.float64),
        rtol=0,
        atol=1e-6,
    )
    d_q, d_qd = model.inverse_dynamics_derivatives(qt, qdt, qddt)
    h = 1e-6
    eye = torch.eye(4, dtype=torch.float64)
    ref_q = torch.stack(
        [
            (
                model.inverse_dynamics(qt + h * e, qdt, qddt)
                - model.inverse_dynamics(qt - h * e, qdt, qddt)
            )
            / (2 * h)
            for e in eye
        ],
        -1,
    )
    ref_v = torch.stack(
        [
            (
                model.inverse_dynamics(qt, qdt + h * e, qddt)
                - model.inverse_dynamics(qt, qdt - h * e, qddt)
            )
            / (2 * h)
            for e in eye
        ],
        -1,
    )
    torch.testing.assert_close(d_q, ref_q, rtol=1e-7, atol=1e-7)
    torch.testing.assert_close(d_qd, ref_v, rtol=1e-7, atol=1e-7)
    # the world-frame mass matrix of linearize equals the CRBA one
    tree = model.tree
    t = rnea_derivatives.world_terms(
        tree, qt.T.contiguous(), qdt.T.contiguous(), tree.constants(qt)
    )
    h_world = rnea_derivatives.world_mass_matrix(tree, t)
    torch.testing.assert_close(h_world.permute(2, 0, 1), model.mass_matrix(qt))
