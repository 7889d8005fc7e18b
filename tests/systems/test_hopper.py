"""Planar hopper: kinematics vs the URDF, linearize vs float64 finite differences in every contact
mode, rest forces vs the weight and PyBullet, flight and free fall vs PyBullet."""

from __future__ import annotations

import contextlib

import pybullet as p
import pybullet_data
import pytest
import torch

from torchrl_veronica.systems import RigidBodyModel
from torchrl_veronica.systems.hopper import HOPPER_URDF, PlanarHopper
from torchrl_veronica.systems.soft_contact import SoftContact

GRAVITY = 9.81


@pytest.fixture(scope="module")
def hopper():
    return PlanarHopper().double()


@contextlib.contextmanager
def bullet_hopper(dt, substeps, friction=0.8):
    """The hopper URDF on pybullet_data's plane (rigid contacts, friction ``μ``), torque control,
    link damping zeroed, ``fixedTimeStep = dt / substeps``."""
    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=dt / substeps, numSubSteps=0, physicsClientId=cid)
        plane = p.loadURDF(pybullet_data.getDataPath() + "/plane.urdf", physicsClientId=cid)
        rid = p.loadURDF(
            HOPPER_URDF, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid
        )
        for j in range(-1, p.getNumJoints(rid, physicsClientId=cid)):
            p.changeDynamics(
                rid, j, linearDamping=0.0, angularDamping=0.0, maxJointVelocity=1e6,
                lateralFriction=friction, restitution=0.0, physicsClientId=cid,
            )  # fmt: skip
        p.changeDynamics(plane, -1, lateralFriction=friction, restitution=0.0, physicsClientId=cid)
        p.setJointMotorControlArray(
            rid, list(range(5)), p.VELOCITY_CONTROL, forces=[0.0] * 5, physicsClientId=cid
        )
        yield cid, rid, plane
    finally:
        p.disconnect(cid)


def _bullet_state(cid, rid):
    st = p.getJointStates(rid, list(range(5)), physicsClientId=cid)
    return torch.tensor([s[0] for s in st] + [s[1] for s in st], dtype=torch.float64)


def _bullet_reset(cid, rid, x):
    for j in range(5):
        p.resetJointState(rid, j, float(x[j]), float(x[5 + j]), physicsClientId=cid)


def _bullet_step(cid, rid, u, substeps):
    for _ in range(substeps):
        p.setJointMotorControlArray(
            rid, [3, 4], p.TORQUE_CONTROL, forces=[float(v) for v in u], physicsClientId=cid
        )
        p.stepSimulation(physicsClientId=cid)


def _pd(x, x_ref, u_ref, kp=40.0, kd=0.5):
    """Joint PD around the rest posture (gains within the 10 ms sampling's stability)."""
    return u_ref + kp * (x_ref[3:5] - x[3:5]) - kd * x[8:10]


def test_contact_kinematics_match_urdf(hopper):
    model = RigidBodyModel.from_urdf(HOPPER_URDF)
    q = torch.randn(64, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    pos, _, _ = hopper.contact_kinematics(q)
    for i, link in enumerate(("heel", "toe")):
        ref = model.link_position(q, link)
        torch.testing.assert_close(pos[:, i], ref[:, [0, 2]], atol=1e-12, rtol=0)
        assert ref[:, 1].abs().max() < 1e-12  # planar
    # Jacobian = derivative of the position (central differences in float64)
    _, _, jac = hopper.contact_kinematics(q)
    eps = 1e-6
    for k in range(5):
        e = torch.zeros(5, dtype=torch.float64)
        e[k] = eps
        fd = (hopper.contact_kinematics(q + e)[0] - hopper.contact_kinematics(q - e)[0]) / (2 * eps)
        torch.testing.assert_close(jac[..., k], fd, atol=1e-8, rtol=0)


def test_urdf_masses_and_limits_as_documented(hopper):
    assert hopper.total_mass == pytest.approx(4.8)
    assert hopper.model.joint_names == ["slide_x", "slide_z", "pitch", "hip", "knee"]
    assert hopper.control_high.tolist() == [60.0, 60.0]
    with pytest.raises(ValueError, match="substeps"):
        PlanarHopper(substeps=0)
    with pytest.raises(ValueError, match="torque_limit"):
        PlanarHopper(torque_limit=-1.0)


def test_rest_state_carries_the_weight(hopper):
    x0, u0 = hopper.rest_state()
    fn, ft = hopper.contact_forces(x0)
    # both points loaded, frictionless at rest, the weight carried exactly
    assert bool((fn > 5.0).all())
    assert ft.abs().max() < 1e-9
    assert float(fn.sum()) == pytest.approx(hopper.total_mass * GRAVITY, rel=1e-9)
    # the moment balance about the centre of mass: Σ f_n (x_c − x_com) = 0
    x1 = hopper.step(x0, u0)
    assert (x1 - x0).abs().max() < 1e-9
    # penetrations ~ f_n / k (a millimetre or so)
    gaps = hopper.contact_gaps(x0)
    assert bool(((gaps < -5e-4) & (gaps > -3e-3)).all())


def _states_in_modes(hopper):
    """A flight state, a toe-only (single support) state and a double-support state, moving."""
    x0, u0 = hopper.rest_state()
    gen = torch.Generator().manual_seed(1)
    vel = 0.3 * torch.randn(5, dtype=torch.float64, generator=gen)
    flight = x0.clone()
    flight[1] += 0.2
    flight[5:] = vel
    single = x0.clone()
    single[2] += 0.05  # pitched forward: the heel lifts 12 mm above the toe; base onto the toe
    gaps = hopper.contact_gaps(single)
    single[1] -= float(gaps[1]) + 1.5e-3
    single[5:] = 0.1 * vel
    double = x0.clone()
    double[5:] = 0.1 * vel
    return {"flight": flight, "single": single, "double": double}, u0


@pytest.mark.parametrize("mode", ["flight", "single", "double"])
def test_linearize_matches_finite_differences(hopper, mode):
    states, u0 = _states_in_modes(hopper)
    x = states[mode]
    gaps = hopper.contact_gaps(x)
    expect = {"flight": (False, False), "single": (False, True), "double": (True, True)}[mode]
    # the mode holds over the whole step (contact within 0, clear when > 10 smoothing widths)
    x1 = hopper.step(x, u0)
    for g in (gaps, hopper.contact_gaps(x1)):
        assert [bool(v < 0) for v in g] == list(expect)
        assert bool((g[~torch.tensor(expect)] > 0.005).all())
    u = u0 + torch.tensor([1.0, -2.0], dtype=torch.float64)
    fx, fu = hopper.linearize(x.unsqueeze(0), u.unsqueeze(0))
    eps = 1e-6
    fd_x = torch.stack(
        [
            (hopper.step(x + eps * e, u) - hopper.step(x - eps * e, u)) / (2 * eps)
            for e in torch.eye(10, dtype=torch.float64)
        ],
        -1,
    )
    fd_u = torch.stack(
        [
            (hopper.step(x, u + eps * e) - hopper.step(x, u - eps * e)) / (2 * eps)
            for e in torch.eye(2, dtype=torch.float64)
        ],
        -1,
    )
    scale = fd_x.abs().max()
    torch.testing.assert_close(fx[0], fd_x, atol=1e-6 * scale, rtol=0)
    torch.testing.assert_close(fu[0], fd_u, atol=1e-6 * fd_u.abs().max(), rtol=0)
    if mode != "flight":  # contact makes the Jacobian differ from the free-flight one
        free = PlanarHopper(contact=SoftContact(stiffness=1e-6, damping=0.0)).double()
        x_air = x.clone()
        x_air[1] += 1.0
        fx_air, _ = free.linearize(x_air.unsqueeze(0), u.unsqueeze(0))
        assert (fx[0] - fx_air[0]).abs().max() > 1.0


def test_linearize_batched_float32(hopper):
    states, u0 = _states_in_modes(hopper)
    x = torch.stack(list(states.values()))
    u = u0.expand(3, 2)
    fx64, fu64 = hopper.linearize(x, u)
    hop32 = PlanarHopper().float()
    fx32, fu32 = hop32.linearize(x.float(), u.float())
    assert fx32.dtype == torch.float32
    torch.testing.assert_close(fx32.double(), fx64, atol=1e-3 * fx64.abs().max(), rtol=0)
    torch.testing.assert_close(fu32.double(), fu64, atol=1e-3 * fu64.abs().max(), rtol=0)


def test_flight_matches_pybullet_per_step(hopper):
    """In flight the torch step is PyBullet's step (1e-10 per step, like the arm)."""
    gen = torch.Generator().manual_seed(2)
    x0, _ = hopper.rest_state()
    x = x0.clone()
    x[1] += 1.0
    x[2:5] += 0.2 * torch.randn(3, dtype=torch.float64, generator=gen)
    x[5:] = torch.randn(5, dtype=torch.float64, generator=gen)
    u = 5.0 * torch.randn(20, 2, dtype=torch.float64, generator=gen)
    with bullet_hopper(hopper.dt, hopper.substeps) as (cid, rid, _):
        _bullet_reset(cid, rid, x)
        err = 0.0
        for t in range(20):
            ref = _bullet_state(cid, rid)
            nxt = hopper.step(ref, u[t])
            _bullet_step(cid, rid, u[t], hopper.substeps)
            err = max(err, float((nxt - _bullet_state(cid, rid)).abs().max()))
    assert bool((hopper.contact_gaps(nxt) > 0.3).all())
    assert err < 1e-10


def test_standing_at_rest_against_pybullet(hopper):
    """Standing under the same joint PD for 1.5 s: PyBullet's rigid contacts carry the weight
    with the same heel/toe split as the soft model within 2 N (of 47 N), the base within 3 mm
    (measured: 18.9 / 28.1 N against 17.8 / 29.3 N, base 1.9 mm higher in PyBullet)."""
    x0, u0 = hopper.rest_state()
    xt = x0.clone()
    with bullet_hopper(hopper.dt, hopper.substeps) as (cid, rid, plane):
        _bullet_reset(cid, rid, x0)
        for _ in range(150):
            xb = _bullet_state(cid, rid)
            _bullet_step(cid, rid, _pd(xb, x0, u0), hopper.substeps)
            xt = hopper.step(xt, _pd(xt, x0, u0))
        xb = _bullet_state(cid, rid)
        contacts = p.getContactPoints(rid, plane, physicsClientId=cid)
        f_bullet = {c[3]: c[9] for c in contacts}  # link index -> normal force
    fn, _ = hopper.contact_forces(xt)
    weight = hopper.total_mass * GRAVITY
    assert (xt - x0).abs().max() < 1e-8  # the torch model stays at its equilibrium
    assert sorted(f_bullet) == [6, 7]  # heel and toe links touch the plane
    assert sum(f_bullet.values()) == pytest.approx(weight, rel=0.05)
    assert abs(f_bullet[6] - float(fn[0])) < 2.0
    assert abs(f_bullet[7] - float(fn[1])) < 2.0
    assert abs(float(xb[1] - xt[1])) < 3e-3
    assert abs(float(xb[2] - xt[2])) < 0.02


def test_free_fall_onto_the_ground_against_pybullet(hopper):
    """Dropped 5 cm under the joint PD: identical (1e-9) until touchdown; over the 1.5 s after
    release the base heights agree within 1.5 cm and the pitch within 0.15 rad (measured:
    1.07 cm, 0.087 rad; both rock on the weak PD at ~1 Hz and stay standing)."""
    x0, u0 = hopper.rest_state()
    start = x0.clone()
    start[1] += 0.05
    xt = start.clone()
    traj_t, traj_b, in_air = [], [], []
    with bullet_hopper(hopper.dt, hopper.substeps) as (cid, rid, _):
        _bullet_reset(cid, rid, start)
        for _ in range(150):
            xb = _bullet_state(cid, rid)
            traj_t.append(xt)
            traj_b.append(xb)
            # clear of the ground by 20 smoothing widths: soft forces below 1e-7 N
            in_air.append(bool((hopper.contact_gaps(xt) > 0.01).all()))
            _bullet_step(cid, rid, _pd(xb, x0, u0), hopper.substeps)
            xt = hopper.step(xt, _pd(xt, x0, u0))
    traj_t, traj_b = torch.stack(traj_t), torch.stack(traj_b)
    touchdown = in_air.index(False)
    assert 4 <= touchdown <= 11  # about √(2·0.05/g) = 0.1 s to touchdown
    assert (traj_t[:touchdown] - traj_b[:touchdown]).abs().max() < 1e-9
    assert (traj_t[:, 1] - traj_b[:, 1]).abs().max() < 0.015
    assert (traj_t[:, 2] - traj_b[:, 2]).abs().max() < 0.15
    for traj in (traj_t, traj_b):  # standing at the end: upright, base near its rest height
        assert abs(float(traj[-1, 2])) < 0.2
        assert abs(float(traj[-1, 1] - x0[1])) < 0.015
