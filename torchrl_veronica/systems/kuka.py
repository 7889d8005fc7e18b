"""KUKA LBR iiwa 14 from pybullet_data ``kuka_iiwa/model.urdf`` with 3, 5 or 7 active joints."""

from __future__ import annotations

import os
from collections.abc import Sequence

import pybullet_data

from .._utils import check_nonnegative
from .rigid_body_dynamics import RigidBodyDynamics
from .rigid_body_model import RigidBodyModel

#: Active joints (1-based joint numbers of the iiwa) per number of degrees of freedom.
KUKA_ACTIVE_JOINTS = {3: (2, 4, 6), 5: (1, 2, 4, 5, 6), 7: (1, 2, 3, 4, 5, 6, 7)}


class KukaIiwa(RigidBodyDynamics):
    """Torque-controlled iiwa; inactive joints locked at ``0`` rad (paper Sec. 4).

    ``dof=3`` keeps joints 2, 4, 6 (a planar arm in the x-z plane), ``dof=5`` joints 1, 2, 4, 5, 6,
    ``dof=7`` all seven. ``x = [q, q̇]`` of the active joints, ``u`` = their torques, bounded by
    the URDF effort limits (±300 N m). URDF joint damping 0.5 N m s/rad on every joint.

    Args:
        dof: 3, 5 or 7.
        payload_mass: point mass (kg) rigidly held at the flange (origin of ``lbr_iiwa_link_7``),
            e.g. the 5 kg object of pick-and-place.
        dt: time step (s). Semi-implicit Euler with the URDF damping (0.5 on every joint) is
            stable only for ``dt < 2 / λ_max(H⁻¹ D)``: about 0.031 s for dof 3 and 5, but only
            0.0036 s for dof 7 (joint 7 drives a 0.001 kg m² flange). PyBullet shows the same
            instability since it applies damping explicitly too.
        joint_damping: override of the URDF joint damping (scalar or ``[dof]``); pass the same
            values to the simulator.

    Attributes:
        urdf_path, joint_indices (PyBullet indices of the active joints), locked_positions
        (``{PyBullet joint index: angle}``), ee_link (``"lbr_iiwa_link_7"``), payload_link,
        payload_offset.
    """

    def __init__(
        self,
        dof: int = 7,
        payload_mass: float = 0.0,
        dt: float = 0.01,
        *,
        joint_damping: float | Sequence[float] | None = None,
    ) -> None:
        if isinstance(dof, bool) or dof not in KUKA_ACTIVE_JOINTS:
            raise ValueError(f"dof must be one of {sorted(KUKA_ACTIVE_JOINTS)}, got {dof!r}")
        payload_mass = check_nonnegative("payload_mass", payload_mass)
        path = os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")
        active = [f"lbr_iiwa_joint_{k}" for k in KUKA_ACTIVE_JOINTS[dof]]
        model = RigidBodyModel.from_urdf(
            path,
            active_joints=active,
            payload_mass=payload_mass,
            payload_link="lbr_iiwa_link_7",
            payload_offset=(0.0, 0.0, 0.0),
            joint_damping=joint_damping,
        )
        super().__init__(model, dt)
        self.payload_link = "lbr_iiwa_link_7"
        self.payload_offset = (0.0, 0.0, 0.0)
        self.dof = dof
        self.payload_mass = payload_mass
        self.urdf_path = path
        self.joint_indices = list(model.pybullet_joint_indices)
        # Every joint of this URDF is movable and numbered k-1 by PyBullet.
        self.locked_positions = {
            int(name.rsplit("_", 1)[1]) - 1: float(v) for name, v in model.locked_positions.items()
        }
        self.ee_link = "lbr_iiwa_link_7"
