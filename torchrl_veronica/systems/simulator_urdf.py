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
from .urdf_parser import axis_angle_matrix, rpy_matrix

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


def _urdf_masses(robot: ET.Element) -> dict[str, float]:
    """``{link: mass}`` (kg) of the URDF's links that have mass."""
    out = {}
    for link in robot.findall("link"):
        mass_el = link.find("inertial/mass")
        if mass_el is not None and float(mass_el.get("value", "0")) > 0.0:
            out[link.get("name")] = float(mass_el.get("value"))
    return out


def offset_link_masses(
    model: RigidBodyModel,
    mass_offset: float,
    mass_floor: float | None = None,
    *,
    names: tuple[str, str] = ("mass_offset", "mass_floor"),
) -> dict[str, tuple[float, float]]:
    """``{link: (URDF mass, simulated mass)}`` (kg) of every link of ``model``'s URDF that has
    mass, each ``mass_offset`` heavier (the model-mismatch experiment; links without mass and
    the payload are not changed).

    A link must keep a positive mass: an offset that leaves one at or below 0 kg is an error,
    unless ``mass_floor`` (kg, > 0) is given, which then floors every offset mass explicitly
    (``max(m + offset, mass_floor)``). ``names``: the setting names the messages use.

    Raises:
        ValueError: a non-finite offset, a floor that is not a number > 0, or a link left
            without mass (naming each such link, its mass and the allowed offsets).

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> model = make_task("cartpole_swingup").bullet.model
        >>> offset_link_masses(model, -0.05)["pole"]
        (0.1, 0.05)
        >>> offset_link_masses(model, -0.25, 0.001)["pole"]
        (0.1, 0.001)
    """
    key, floor_key = names
    try:
        off = float(mass_offset)
    except (TypeError, ValueError):
        raise ValueError(f"{key} must be a number (kg), got {mass_offset!r}") from None
    if not math.isfinite(off):
        raise ValueError(f"{key} must be finite, got {mass_offset!r}")
    if mass_floor is not None:
        mass_floor = check_positive(floor_key, mass_floor)
    if not isinstance(model, RigidBodyModel) or model.urdf_path is None:
        raise ValueError("model must be a RigidBodyModel built by RigidBodyModel.from_urdf")
    masses = _urdf_masses(ET.parse(model.urdf_path).getroot())
    if not masses:
        return {}
    if mass_floor is not None:
        return {k: (m, max(m + off, mass_floor)) for k, m in masses.items()}
    bad = {k: m for k, m in masses.items() if m + off <= 0.0}
    if bad:
        lightest = min(masses, key=masses.get)
        links = ", ".join(f"{k!r} ({m:g} kg -> {m + off:+g} kg)" for k, m in bad.items())
        raise ValueError(
            f"{key}={off:g} kg leaves {len(bad)} link(s) of {os.path.basename(model.urdf_path)!r}"
            f" without mass: {links}; every link's mass must stay > 0 kg, so {key} must be > "
            f"{-masses[lightest]:g} kg (the lightest link, {lightest!r}, weighs "
            f"{masses[lightest]:g} kg), or set {floor_key} (kg) to floor the offset masses "
            "explicitly (the report then states it)"
        )
    return {k: (m, m + off) for k, m in masses.items()}


def write_simulator_urdf(
    model: RigidBodyModel,
    path: str | os.PathLike | None = None,
    *,
    mass_offset: float = 0.0,
    mass_floor: float | None = None,
    joint_limits: bool = True,
) -> str:
    """Write the simulator URDF of ``model``; return its path.

    Args:
        model: built by :meth:`RigidBodyModel.from_urdf`.
        path: output file; ``None`` = a fresh file in the temp directory.
        mass_offset: added to the mass of every link of the robot that has mass (e.g. ``-0.25``
            for the model-mismatch experiment); inertia tensors are kept; the payload is not
            changed (:func:`offset_link_masses`).
        mass_floor: floor (kg) of the offset masses; ``None``: an offset that leaves a link
            without mass is an error.
        joint_limits: keep the URDF position limits of the active joints. PyBullet enforces them
            (a constraint the smooth model lacks, so trajectories that reach a limit differ);
            ``False`` writes ``lower > upper``, which PyBullet reads as "no limit".

    Raises:
        ValueError: model without a source URDF, a bad ``mass_offset`` or ``mass_floor``
            (:func:`offset_link_masses`).
    """
    if not isinstance(model, RigidBodyModel) or model.urdf_path is None:
        raise ValueError("model must be a RigidBodyModel built by RigidBodyModel.from_urdf")
    masses = offset_link_masses(model, mass_offset, mass_floor) if mass_offset else {}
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
            rot = rpy_matrix([float(v) for v in origin.get("rpy", "0 0 0").split()])
            ax_el = joint.find("axis")
            axis = np.array(
                [float(v) for v in (ax_el.get("xyz") if ax_el is not None else "1 0 0").split()]
            )
            axis = axis / np.linalg.norm(axis)
            if joint.get("type") == "prismatic":
                xyz = xyz + rot @ (axis * val)
            else:
                rot = rot @ axis_angle_matrix(axis, val)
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
    for link in robot.findall("link"):
        if link.get("name") in masses:
            link.find("inertial/mass").set("value", repr(masses[link.get("name")][1]))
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
