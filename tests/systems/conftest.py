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


class _Bullet:
    robot = staticmethod(bullet_robot)
    set_state = staticmethod(set_state)
    get_state = staticmethod(get_state)


@pytest.fixture
def bullet():
    """PyBullet helpers: ``robot(urdf, dt=, joint_damping=)``, ``set_state``, ``get_state``."""
    return _Bullet
