import numpy as np
import pytest
import torch

from torchrl_veronica.systems import (
    CartPole,
    KukaIiwa,
    RigidBodyDynamics,
    RigidBodyModel,
    write_simulator_urdf,
)


def _random_state(rng, dyn, n, scale=1.0):
    q = rng.uniform(-scale, scale, (n, dyn.nq))
    qd = rng.uniform(-scale, scale, (n, dyn.nq))
    return q, qd


@pytest.mark.parametrize("dof", [7, 5, 3])
def test_one_step_matches_pybullet_torque_control(dof, bullet):
    dyn = KukaIiwa(dof, dt=0.01).double()
    urdf = dyn.urdf_path if dof == 7 else write_simulator_urdf(dyn.model)
    rng = np.random.default_rng(dof)
    q, qd = _random_state(rng, dyn, 4, scale=1.5)
    # moderate torques: PyBullet clamps joint speeds at 100 rad/s (the flange joint has 0.001 kg m²)
    u = rng.uniform(-5.0, 5.0, (4, dof))
    ref = np.stack(
        [
            bullet.rollout(urdf, dyn.joint_indices, q[i], qd[i], u[i : i + 1], dt=dyn.dt)[1]
            for i in range(4)
        ]
    )
    x = torch.tensor(np.concatenate([q, qd], -1))
    got = dyn.step(x, torch.tensor(u))
    torch.testing.assert_close(got, torch.tensor(ref), rtol=0, atol=1e-10)


def test_cartpole_100_step_replay_matches_pybullet(bullet):
    dyn = CartPole(dt=0.02).double()
    rng = np.random.default_rng(0)
    u = rng.uniform(-20.0, 20.0, (100, 1))
    q0, qd0 = np.array([0.1, 2.5]), np.array([-0.3, 1.0])
    tau = np.concatenate([u, np.zeros_like(u)], -1)  # the pole is unactuated
    ref = bullet.rollout(dyn.urdf_path, dyn.joint_indices, q0, qd0, tau, dt=dyn.dt)
    x = torch.tensor(np.concatenate([q0, qd0]))
    xs = [x]
    for t in range(100):
        x = dyn.step(x, torch.tensor(u[t]))
        xs.append(x)
    torch.testing.assert_close(torch.stack(xs), torch.tensor(ref), rtol=0, atol=1e-9)


def test_kuka3_payload_100_step_replay_with_locked_joints(bullet):
    """Locked joints as fixed joints + a point-mass payload link, via write_simulator_urdf."""
    dyn = KukaIiwa(3, payload_mass=5.0, dt=0.01).double()
    urdf = write_simulator_urdf(dyn.model, joint_limits=False)
    rng = np.random.default_rng(1)
    q0, qd0 = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 3)
    x = torch.tensor(np.concatenate([q0, qd0]))
    # gravity compensation of the initial pose plus noise keeps the motion moderate
    u = dyn.model.gravity_torques(x[:3]).numpy() + rng.uniform(-10, 10, (100, 3))
    ref = bullet.rollout(urdf, dyn.joint_indices, q0, qd0, u, dt=dyn.dt)
    xs = [x]
    for t in range(100):
        x = dyn.step(x, torch.tensor(u[t]))
        xs.append(x)
    torch.testing.assert_close(torch.stack(xs), torch.tensor(ref), rtol=0, atol=1e-9)


def test_joint_damping_override_matches_pybullet_change_dynamics(bullet):
    """PyBullet applies joint damping as the explicit torque −d q̇, as the model does."""
    dyn = KukaIiwa(7, dt=0.005, joint_damping=2.0).double()
    rng = np.random.default_rng(2)
    q, qd = rng.uniform(-1, 1, 7), rng.uniform(-3, 3, 7)
    u = rng.uniform(-20, 20, (1, 7))
    damp = {j: 2.0 for j in range(7)}
    ref = bullet.rollout(dyn.urdf_path, range(7), q, qd, u, dt=dyn.dt, joint_damping=damp)[1]
    got = dyn.step(torch.tensor(np.concatenate([q, qd])), torch.tensor(u[0]))
    torch.testing.assert_close(got, torch.tensor(ref), rtol=0, atol=1e-10)
    # with the URDF's damping (0.5) the step differs: the override is really used
    urdf_step = (
        KukaIiwa(7, dt=0.005)
        .double()
        .step(torch.tensor(np.concatenate([q, qd])), torch.tensor(u[0]))
    )
    assert (urdf_step - got).abs().max() > 1e-4


def test_mass_offset_urdf_changes_the_simulator_only(bullet):
    dyn = KukaIiwa(3).double()
    before = dyn.model.mass_matrix(torch.full((3,), 0.3, dtype=torch.float64))
    urdf = write_simulator_urdf(dyn.model, mass_offset=-0.25)
    import pybullet as p

    with bullet.robot(urdf) as (cid, rid, nj):
        masses = [p.getDynamicsInfo(rid, j, physicsClientId=cid)[0] for j in range(nj)]
        h = np.array(p.calculateMassMatrix(rid, [0.3] * 3, physicsClientId=cid))
    np.testing.assert_allclose(masses, [3.75, 3.75, 2.75, 2.45, 1.45, 1.55, 0.05])
    assert np.abs(h - before.numpy()).max() > 1e-3
    torch.testing.assert_close(
        dyn.model.mass_matrix(torch.full((3,), 0.3, dtype=torch.float64)), before
    )


@pytest.mark.parametrize("method", ["analytic", "autodiff"])
@pytest.mark.parametrize(
    "make",
    [lambda: CartPole(), lambda: KukaIiwa(7), lambda: KukaIiwa(3, payload_mass=5.0)],
    ids=["cartpole", "kuka7", "kuka3_payload"],
)
def test_linearize_matches_central_differences(make, method):
    dyn = make().double()
    dyn.linearize_method = method
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, dyn.state_dim, generator=g, dtype=torch.float64) * 2 - 1
    u = (torch.rand(2, 3, dyn.control_dim, generator=g, dtype=torch.float64) * 2 - 1) * 10
    fx, fu = dyn.linearize(x, u)
    assert fx.shape == (2, 3, dyn.state_dim, dyn.state_dim)
    assert fu.shape == (2, 3, dyn.state_dim, dyn.control_dim)
    h = 1e-6
    ex = torch.eye(dyn.state_dim, dtype=torch.float64)
    eu = torch.eye(dyn.control_dim, dtype=torch.float64)
    fd_x = torch.stack(
        [(dyn.step(x + h * e, u) - dyn.step(x - h * e, u)) / (2 * h) for e in ex], -1
    )
    fd_u = torch.stack(
        [(dyn.step(x, u + h * e) - dyn.step(x, u - h * e)) / (2 * h) for e in eu], -1
    )
    torch.testing.assert_close(fx, fd_x, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(fu, fd_u, rtol=1e-6, atol=1e-7)
    if method == "analytic":  # chunked evaluation of a large batch gives the same Jacobians
        dyn.linearize_chunk = 4
        fx_c, fu_c = dyn.linearize(x, u)
        torch.testing.assert_close(fx_c, fx, rtol=0, atol=1e-12)
        torch.testing.assert_close(fu_c, fu, rtol=0, atol=1e-12)


def test_float32_linearize_accuracy_and_float64_option():
    dyn = KukaIiwa(7)
    g = torch.Generator().manual_seed(4)
    x = torch.rand(64, 14, generator=g, dtype=torch.float64) * 2 - 1
    u = (torch.rand(64, 7, generator=g, dtype=torch.float64) * 2 - 1) * 20
    ref, _ = dyn.double().linearize(x, u)
    dyn = dyn.float()

    def rel(a):
        return float(((a.double() - ref).abs().amax((-1, -2)) / ref.abs().amax((-1, -2))).max())

    fx32, _ = dyn.linearize(x.float(), u.float())
    assert fx32.dtype == torch.float32 and rel(fx32) < 3e-3
    dyn.linearize_dtype = torch.float64
    fx64, _ = dyn.linearize(x.float(), u.float())
    assert fx64.dtype == torch.float32 and rel(fx64) < 1e-5


def test_control_limits_and_actuation():
    k = KukaIiwa(5)
    torch.testing.assert_close(k.control_high, torch.full((5,), 300.0))
    torch.testing.assert_close(k.control_low, torch.full((5,), -300.0))
    cp = CartPole(force_limit=12.0)
    assert cp.state_dim == 4 and cp.control_dim == 1
    torch.testing.assert_close(cp.control_high, torch.tensor([12.0]))
    torch.testing.assert_close(cp.joint_torques(torch.tensor([[3.0]])), torch.tensor([[3.0, 0.0]]))
    model = RigidBodyModel.from_urdf(k.urdf_path, active_joints=[0, 1])
    dyn = RigidBodyDynamics(model, 0.01, control_low=[-5.0, -6.0], control_high=[5.0, 6.0])
    torch.testing.assert_close(
        dyn.clamp_control(torch.tensor([9.0, -9.0])), torch.tensor([5.0, -6.0])
    )
    # the unactuated pole gets no torque: its acceleration equals the free one
    x = torch.tensor([0.0, 0.4, 0.0, 0.0], dtype=torch.float64)
    cp = cp.double()
    a = cp.step(x, torch.tensor([5.0], dtype=torch.float64))
    q_only = cp.model.forward_dynamics(x[:2], x[2:], torch.tensor([5.0, 0.0], dtype=torch.float64))
    torch.testing.assert_close((a[2:] - x[2:]) / cp.dt, q_only)


def test_bad_input_raises():
    k = KukaIiwa(3)
    with pytest.raises(ValueError, match="state must have last dim 6"):
        k.step(torch.zeros(2, 5), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="control must have last dim 3"):
        k.linearize(torch.zeros(2, 6), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="batch shapes differ"):
        k.step(torch.zeros(2, 6), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="actuated joint 'x'"):
        RigidBodyDynamics(k.model, 0.01, actuated_joints=["x"])
    with pytest.raises(ValueError, match="linearize_method"):
        RigidBodyDynamics(k.model, 0.01, linearize_method="fd")
    with pytest.raises(ValueError, match="model must be a RigidBodyModel"):
        RigidBodyDynamics(object(), 0.01)
    with pytest.raises(ValueError, match="dt"):
        RigidBodyDynamics(k.model, -0.01)
    with pytest.raises(ValueError, match="mass_offset"):
        write_simulator_urdf(k.model, mass_offset=float("nan"))


def test_pybullet_default_link_damping_must_be_zeroed():
    """PyBullet's default 0.04 linear/angular link damping is not in the model: left on, the
    simulator step differs from RigidBodyDynamics.step (so envs zero it)."""
    import pybullet as p

    dyn = KukaIiwa(7, dt=0.002).double()
    q, qd = np.full(7, 0.3), np.full(7, 2.0)
    u = np.ones(7)
    cid = p.connect(p.DIRECT)
    try:
        rid = p.loadURDF(
            dyn.urdf_path,
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=dyn.dt, numSubSteps=0, physicsClientId=cid)
        p.setJointMotorControlArray(
            rid, list(range(7)), p.VELOCITY_CONTROL, forces=[0.0] * 7, physicsClientId=cid
        )
        for j in range(7):
            p.resetJointState(rid, j, q[j], qd[j], physicsClientId=cid)
        p.setJointMotorControlArray(
            rid, list(range(7)), p.TORQUE_CONTROL, forces=u.tolist(), physicsClientId=cid
        )
        p.stepSimulation(physicsClientId=cid)
        qd_sim = np.array(
            [s[1] for s in p.getJointStates(rid, list(range(7)), physicsClientId=cid)]
        )
    finally:
        p.disconnect(cid)
    got = dyn.step(torch.tensor(np.concatenate([q, qd])), torch.tensor(u))[7:].numpy()
    assert np.abs(got - qd_sim).max() > 1e-6


def test_large_batch_code_path_matches_small_batches():
    """Large batches take the row-wise cross-product path; it equals the small-batch one."""
    dyn = KukaIiwa(7).double()
    g = torch.Generator().manual_seed(3)
    x = torch.rand(9000, 14, generator=g, dtype=torch.float64) * 2 - 1
    u = (torch.rand(9000, 7, generator=g, dtype=torch.float64) * 2 - 1) * 10
    big = dyn.step(x, u)
    fx, fu = dyn.linearize(x, u)
    h = dyn.model.mass_matrix(x[:, :7])
    idx = torch.arange(0, 9000, 997)
    small = dyn.step(x[idx], u[idx])
    fx_s, fu_s = dyn.linearize(x[idx], u[idx])
    torch.testing.assert_close(big[idx], small, rtol=0, atol=1e-12)
    torch.testing.assert_close(fx[idx], fx_s, rtol=0, atol=1e-11)
    torch.testing.assert_close(fu[idx], fu_s, rtol=0, atol=1e-11)
    torch.testing.assert_close(h[idx], dyn.model.mass_matrix(x[idx, :7]), rtol=0, atol=1e-12)
