"""A URDF for the simulator that has exactly the dynamics of a :class:`RigidBodyModel`.

Locked joints become ``fixed`` joints at their locked position (PyBullet keeps fixed joints as
joints, so the PyBullet indices of all joints are unchanged), the payload becomes a fixed child link
holding a point mass, the damping of the active joints is set to the model's, and mesh paths are
made absolute (``package://`` ones too, found under the URDF's folder or its parents). Loading
it with ``URDF_USE_INERTIA_FROM_FILE``, zeroing the links' default 0.04 linear/angular damping
and disabling the velocity motors gives a simulator whose torque-controlled step equals
:meth:`RigidBodyDynamics.step` (tests/systems/test_rigid_body_dynamics.py).
"""

from __future__ import annotations

import math
import os
import tempfile
import xml.etree.ElementTree as ET

import numpy as np

from .._utils import check_nonnegative, check_positive
from .rigid_body_model import RigidBodyModel
from .urdf_parser import _axis_angle_matrix, _rpy_matrix

PAYLOAD_LINK_NAME = "veronica_payload"


def _matrix_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    pitch = math.atan2(-r[2, 0], math.hypot(r[2, 1], r[2, 2]))
    if math.hypot(r[2, 1], r[2, 2]) < 1e-12:  # gimbal lock: put everything in yaw
        return 0.0, pitch, math.atan2(-r[0, 1], r[1, 1])
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def _package_file(base: str, rel: str) -> str | None:
    """A ``package://rel`` mesh as PyBullet finds it: ``rel`` under the URDF's folder or one of
    its parents (a ROS package's ``urdf/`` sits beside its ``meshes/``); ``None``: not found."""
    folder = base
    for _ in range(4):
        cand = os.path.join(folder, rel)
        if os.path.isfile(cand):
            return cand
        folder = os.path.dirname(folder)
    return None


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def write_simulator_urdf(
    model: RigidBodyModel,
    path: str | os.PathLike | None = None,
    *,
    mass_offset: float = 0.0,
    min_mass: float = 1e-3,
    joint_limits: bool = True,
) -> str:
    """Write the simulator URDF of ``model``; return its path.

    Args:
        model: built by :meth:`RigidBodyModel.from_urdf`.
        path: output file; ``None`` = a fresh file in the temp directory.
        mass_offset: added to the mass of every link of the robot that has mass (e.g. ``-0.25``
            for the model-mismatch experiment); inertia tensors are kept; the payload is not
            changed.
        min_mass: floor of the offset masses (kg).
        joint_limits: keep the URDF position limits of the active joints. PyBullet enforces them
            (a constraint the smooth model lacks, so trajectories that reach a limit differ);
            ``False`` writes ``lower > upper``, which PyBullet reads as "no limit".

    Raises:
        ValueError: model without a source URDF, non-finite ``mass_offset``, ``min_mass <= 0``.
    """
    if not isinstance(model, RigidBodyModel) or model.urdf_path is None:
        raise ValueError("model must be a RigidBodyModel built by RigidBodyModel.from_urdf")
    mass_offset = float(mass_offset)
    if not math.isfinite(mass_offset):
        raise ValueError(f"mass_offset must be finite, got {mass_offset!r}")
    min_mass = check_positive("min_mass", min_mass)
    src = model.urdf_path
    base = os.path.dirname(os.path.abspath(src))
    tree = ET.parse(src)
    robot = tree.getroot()
    for mesh in robot.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn and "://" not in fn and not os.path.isabs(fn):
            mesh.set("filename", os.path.join(base, fn))
        elif fn.startswith("package://"):
            found = _package_file(base, fn[len("package://") :])
            if found is not None:
                mesh.set("filename", found)
    damping = dict(zip(model.joint_names, model.joint_damping.tolist(), strict=True))
    for joint in robot.findall("joint"):
        name = joint.get("name")
        if name in model.locked_positions:
            val = float(model.locked_positions[name])
            origin = joint.find("origin")
            if origin is None:
                origin = ET.SubElement(joint, "origin")
            xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
            rot = _rpy_matrix([float(v) for v in origin.get("rpy", "0 0 0").split()])
            ax_el = joint.find("axis")
            axis = np.array(
                [float(v) for v in (ax_el.get("xyz") if ax_el is not None else "1 0 0").split()]
            )
            axis = axis / np.linalg.norm(axis)
            if joint.get("type") == "prismatic":
                xyz = xyz + rot @ (axis * val)
            else:
                rot = rot @ _axis_angle_matrix(axis, val)
            origin.set("xyz", _fmt(xyz))
            origin.set("rpy", _fmt(_matrix_rpy(rot)))
            joint.set("type", "fixed")
        elif name in damping:
            dyn = joint.find("dynamics")
            if dyn is None:
                dyn = ET.SubElement(joint, "dynamics")
            dyn.set("damping", repr(float(damping[name])))
            limit = joint.find("limit")
            if not joint_limits and limit is not None and joint.get("type") != "continuous":
                limit.set("lower", "1.0")
                limit.set("upper", "-1.0")
    if mass_offset != 0.0:
        for link in robot.findall("link"):
            mass_el = link.find("inertial/mass")
            if mass_el is not None and float(mass_el.get("value", "0")) > 0.0:
                new = max(float(mass_el.get("value")) + mass_offset, min_mass)
                mass_el.set("value", repr(new))
    if model.payload_mass > 0.0:
        check_nonnegative("payload_mass", model.payload_mass)
        link = ET.SubElement(robot, "link", name=PAYLOAD_LINK_NAME)
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=repr(model.payload_mass))
        ET.SubElement(inertial, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
        joint = ET.SubElement(robot, "joint", name=PAYLOAD_LINK_NAME + "_joint", type="fixed")
        ET.SubElement(joint, "parent", link=model.payload_link)
        ET.SubElement(joint, "child", link=PAYLOAD_LINK_NAME)
        ET.SubElement(joint, "origin", xyz=_fmt(model.payload_offset), rpy="0 0 0")
    if path is None:
        fd, path = tempfile.mkstemp(prefix="veronica_", suffix=".urdf")
        os.close(fd)
    path = os.fspath(path)
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path
