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

#: Maximum joint torques (N m) of the real KUKA LBR iiwa 14 R820, joints A1 … A7, from KUKA's
#: technical data sheet of the LBR iiwa (LBR iiwa 7 R800 / 14 R820 specification, "Axis data:
#: max. torque"): 320, 320, 176, 176, 110, 40, 40. The pybullet_data URDF says 300 on every
#: joint, which lets a policy put ±200 N m on the 0.3 kg wrist.
IIWA14_TORQUE_LIMITS = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
#: ``torque_limits`` names: the URDF's effort limits, or the real iiwa 14's.
TORQUE_LIMIT_SOURCES = ("urdf", "iiwa14")


def kuka_torque_limits(dof: int, torque_limits) -> tuple[float, ...] | None:
    """Per-active-joint torque limits (N m) for ``torque_limits`` = ``"urdf"`` (``None``: the
    URDF's), ``"iiwa14"`` (:data:`IIWA14_TORQUE_LIMITS` of the active joints) or a sequence of
    ``dof`` positive numbers."""
    if isinstance(torque_limits, str):
        if torque_limits not in TORQUE_LIMIT_SOURCES:
            raise ValueError(
                f"torque_limits must be one of {list(TORQUE_LIMIT_SOURCES)} or a list of {dof} "
                f"positive numbers (N m), got {torque_limits!r}"
            )
        if torque_limits == "urdf":
            return None
        return tuple(IIWA14_TORQUE_LIMITS[k - 1] for k in KUKA_ACTIVE_JOINTS[dof])
    try:
        limits = tuple(float(v) for v in torque_limits)
    except TypeError:
        limits = ()
    if len(limits) != dof or not all(0 < v < float("inf") for v in limits):
        raise ValueError(
            f"torque_limits must be one of {list(TORQUE_LIMIT_SOURCES)} or a list of {dof} "
            f"positive numbers (N m), got {torque_limits!r}"
        )
    return limits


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
        torque_limits: ``"urdf"`` (default, ±300 N m), ``"iiwa14"`` (the real robot's,
            :data:`IIWA14_TORQUE_LIMITS`) or ``dof`` numbers (N m): the control box ``±limit``.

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
        torque_limits: str | Sequence[float] = "urdf",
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
        limits = kuka_torque_limits(dof, torque_limits)
        box = (
            {} if limits is None else {"control_low": [-v for v in limits], "control_high": limits}
        )
        super().__init__(model, dt, **box)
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
