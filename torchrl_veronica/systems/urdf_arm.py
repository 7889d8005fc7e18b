"""A torque-controlled fixed-base arm from any URDF: the active joints, the rest locked."""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import pybullet_data

from .rigid_body_dynamics import RigidBodyDynamics
from .rigid_body_model import RigidBodyModel
from .urdf_parser import read_urdf

_REVOLUTE = ("revolute", "continuous")


def resolve_urdf(path: str | os.PathLike, *, base_dir: str | os.PathLike | None = None) -> str:
    """The absolute path of a URDF: ``path`` as given if absolute, else relative to
    ``base_dir`` (a recipe's folder), then to the current directory, then inside pybullet_data.

    Raises:
        ValueError: no such file (the message lists the places tried).

    Examples:
        >>> resolve_urdf("xarm/xarm6_robot.urdf").endswith("pybullet_data/xarm/xarm6_robot.urdf")
        True
    """
    if not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
        raise ValueError(f"urdf must be a file path, got {path!r}")
    path = os.path.expanduser(os.fspath(path))
    if os.path.isabs(path):
        tried = [path]
    else:
        roots = [base_dir] if base_dir is not None else []
        roots += [os.getcwd(), pybullet_data.getDataPath()]
        tried = [os.path.join(os.fspath(r), path) for r in roots]
    for cand in tried:
        if os.path.isfile(cand):
            return os.path.abspath(cand)
    raise ValueError(f"URDF file {path!r} not found; tried {tried}")


def _urdf_joints(path: str) -> tuple[dict[str, str], dict[str, str], dict[str, str]]:
    """``({joint: type}, {joint: child link}, {mimic joint: mimicked})`` of a URDF, in order."""
    text, mimic = read_urdf(path)
    root = ET.fromstring(text)
    types, child = {}, {}
    for joint in root.findall("joint"):
        types[joint.get("name")] = joint.get("type")
        el = joint.find("child")
        child[joint.get("name")] = None if el is None else el.get("link")
    return types, child, mimic


class UrdfArm(RigidBodyDynamics):
    """A fixed-base arm from a URDF, torque-controlled on its active joints (paper App. A).

    ``x = [q, q̇]`` of the active joints, ``u`` = their torques inside ``±torque_limits``; the
    other movable joints are locked (merged into their parent body, fixed joints in the
    simulator). Semi-implicit Euler with the URDF damping, as PyBullet integrates.

    Args:
        urdf: URDF file (absolute, or relative to the current directory or pybullet_data).
        ee_link: the link whose origin is the end effector (any link of the URDF).
        active_joints: joint names; ``None``: every revolute / continuous joint that does not
            mimic another.
        locked_positions: ``{joint name: position}`` of locked joints (default 0).
        torque_limits: ``None``: the URDF's ``<limit effort>``; else one positive number (N m)
            per active joint.
        joint_damping: override of the URDF damping of the active joints (scalar or list).
        dt: time step (s).

    Attributes:
        urdf_path, joint_indices (PyBullet indices of the active joints), locked_positions
        (``{PyBullet joint index: angle}``), ee_link.

    Raises:
        ValueError: a missing file, an unknown link or joint (the valid ones listed), a
            floating / planar joint, a joint type not supported, an active mimic joint, a
            URDF without effort limits and no ``torque_limits``, bad torque limits.

    Examples:
        >>> arm = UrdfArm("xarm/xarm6_robot.urdf", ee_link="link6",
        ...               active_joints=["joint2", "joint3", "joint5"])
        >>> arm.state_dim, arm.control_high.tolist()
        (6, [50.0, 32.0, 32.0])
    """

    def __init__(
        self,
        urdf: str | os.PathLike,
        *,
        ee_link: str,
        active_joints: Sequence[str] | None = None,
        locked_positions: Mapping[str, float] | None = None,
        torque_limits: Sequence[float] | None = None,
        joint_damping: float | Sequence[float] | None = None,
        dt: float = 0.01,
    ) -> None:
        path = resolve_urdf(urdf)
        types, child, mimic = _urdf_joints(path)
        movable = [j for j, t in types.items() if t != "fixed"]
        if active_joints is None:
            active = [j for j in movable if types[j] in _REVOLUTE and j not in mimic]
            if not active:
                raise ValueError(f"{path} has no revolute joints; movable joints: {movable}")
        else:
            if isinstance(active_joints, str) or not isinstance(active_joints, Sequence):
                raise ValueError(
                    f"active_joints must be null or a list of joint names, got {active_joints!r}"
                )
            active = list(active_joints)
            unknown = [j for j in active if j not in movable]
            if unknown:
                raise ValueError(
                    f"active_joints {unknown} are not movable joints of {path}; choose from "
                    f"{movable}"
                )
        locked_positions = dict(locked_positions or {})
        bad = [j for j in locked_positions if j not in movable or j in active]
        if bad:
            locked = [j for j in movable if j not in active]
            raise ValueError(
                f"locked_positions {bad} are not locked joints of {path} (locked: {locked})"
            )
        model = RigidBodyModel.from_urdf(
            path,
            active_joints=active,
            locked_positions=locked_positions,
            joint_damping=joint_damping,
        )
        if ee_link not in model.link_names:
            raise ValueError(
                f"ee_link {ee_link!r} is not a link of {path}; choose from {model.link_names}"
            )
        limits = self._limits(model, torque_limits, path)
        super().__init__(model, dt, control_low=[-v for v in limits], control_high=list(limits))
        self.urdf_path = path
        self.ee_link = ee_link
        self.joint_indices = list(model.pybullet_joint_indices)
        # PyBullet joint k moves link k + 1 of the depth-first order (model.link_names).
        index = {j: model.link_names.index(child[j]) - 1 for j in movable}
        self.locked_positions = {
            index[name]: float(v) for name, v in model.locked_positions.items()
        }

    @staticmethod
    def _limits(model: RigidBodyModel, torque_limits, path: str) -> tuple[float, ...]:
        n = model.nq
        if torque_limits is None:
            limits = tuple(float(v) for v in model.effort_limits)
            names = model.joint_names
            missing = [j for j, v in zip(names, limits, strict=True) if not 0 < v < math.inf]
            if missing:
                raise ValueError(
                    f"{path} gives no effort limit for joints {missing}: set torque_limits "
                    f"(one number per active joint {model.joint_names}, N m)"
                )
            return limits
        try:
            limits = tuple(float(v) for v in torque_limits)
        except (TypeError, ValueError):
            limits = ()
        if len(limits) != n or not all(0 < v < math.inf for v in limits):
            raise ValueError(
                f"torque_limits must be null (the URDF's effort limits) or {n} positive numbers "
                f"(N m, for {model.joint_names}), got {torque_limits!r}"
            )
        return limits
