"""PyBullet reference helpers for the systems tests (DIRECT mode, URDF inertia, damping matched)."""

from __future__ import annotations

import contextlib

import numpy as np
import pybullet as p
import pytest


@contextlib.contextmanager
def bullet_robot(urdf_path, *, dt=0.01, joint_damping=None):
    """A fixed-base robot in its own DIRECT client: gravity −9.81 z, ``fixedTimeStep=dt``, no
    substeps, link linear/angular damping zeroed (PyBullet's default is 0.04), default velocity
    motors disabled. ``joint_damping``: optional ``{joint index: d}`` set via ``changeDynamics``."""
    cid = p.connect(p.DIRECT)
    try:
        rid = p.loadURDF(
            urdf_path, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid
        )
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=dt, numSubSteps=0, physicsClientId=cid)
        nj = p.getNumJoints(rid, physicsClientId=cid)
        for j in range(-1, nj):
            p.changeDynamics(rid, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for j, d in (joint_damping or {}).items():
            p.changeDynamics(rid, j, jointDamping=float(d), physicsClientId=cid)
        p.setJointMotorControlArray(
            rid, list(range(nj)), p.VELOCITY_CONTROL, forces=[0.0] * nj, physicsClientId=cid
        )
        yield cid, rid, nj
    finally:
        p.disconnect(cid)


def set_state(cid, rid, joint_indices, q, qd):
    for k, j in enumerate(joint_indices):
        p.resetJointState(rid, j, float(q[k]), float(qd[k]), physicsClientId=cid)


def get_state(cid, rid, joint_indices):
    st = p.getJointStates(rid, list(joint_indices), physicsClientId=cid)
    return np.array([s[0] for s in st]), np.array([s[1] for s in st])


def rollout(urdf_path, joint_indices, q0, qd0, torques, *, dt, joint_damping=None):
    """Torque-controlled PyBullet replay: states ``[T+1, 2 nq]`` after each step of ``torques``
    ``[T, nq]`` (joint torques of ``joint_indices``) from ``(q0, qd0)``."""
    with bullet_robot(urdf_path, dt=dt, joint_damping=joint_damping) as (cid, rid, _):
        set_state(cid, rid, joint_indices, q0, qd0)
        out = [np.concatenate([np.asarray(q0, float), np.asarray(qd0, float)])]
        for tau in np.asarray(torques, dtype=np.float64):
            p.setJointMotorControlArray(
                rid, list(joint_indices), p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
            out.append(np.concatenate(get_state(cid, rid, joint_indices)))
    return np.stack(out)


class _Bullet:
    robot = staticmethod(bullet_robot)
    set_state = staticmethod(set_state)
    get_state = staticmethod(get_state)
    rollout = staticmethod(rollout)


@pytest.fixture
def bullet():
    """PyBullet helpers: ``robot``, ``set_state``, ``get_state``, ``rollout``."""
    return _Bullet
