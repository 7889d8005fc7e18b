"""URDF parsing for :class:`~torchrl_veronica.systems.RigidBodyModel` (Pinocchio: `parsers/urdf`).

The kinematic tree (joint types, axes, parent links) comes from pytorch-kinematics, the
``<inertial>``, ``<dynamics damping>`` and ``<limit effort>`` data from the URDF parser it bundles;
all origins are rebuilt in float64. The file is first read as bytes by :func:`read_urdf` (any XML
declaration and encoding, comments), keeping only what the dynamics need: ``<gazebo>``,
``<transmission>`` and other extensions, ``<visual>`` / ``<collision>`` (meshes) are dropped;
mimic joints are refused when active and floating or planar joints always, by name.

Every body frame is the URDF child-link frame of its joint; a body's inertia is kept as its mass
``m``, first moment ``h = m c`` and rotational inertia ``I_o`` about the frame origin, which add
up when links are merged. Links attached by fixed joints, and the subtrees behind locked joints,
are merged into their parent body (they cost nothing at run time).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pytorch_kinematics as pk
from pytorch_kinematics.urdf_parser_py.urdf import URDF

#: Joint types of a fixed-base tree the model supports.
MOVABLE = ("revolute", "continuous", "prismatic")
_JOINT_CHILDREN = ("origin", "parent", "child", "axis", "limit", "dynamics")


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _pose(origin) -> tuple[np.ndarray, np.ndarray]:
    if origin is None:
        return np.eye(3), np.zeros(3)
    xyz = origin.xyz if origin.xyz is not None else [0.0, 0.0, 0.0]
    rpy = origin.rpy if origin.rpy is not None else [0.0, 0.0, 0.0]
    return rpy_matrix(rpy), np.asarray(xyz, dtype=np.float64)


@dataclass
class _Inertia:
    """Mass, first moment ``m c`` and inertia about the frame origin, in one frame (float64)."""

    mass: float = 0.0
    first_moment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    @staticmethod
    def at_point(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> _Inertia:
        c = np.asarray(com, dtype=np.float64)
        i_o = inertia_com + mass * (c @ c * np.eye(3) - np.outer(c, c))
        return _Inertia(float(mass), mass * c, i_o)

    def moved(self, rot: np.ndarray, pos: np.ndarray) -> _Inertia:
        """The same inertia expressed in a parent frame where this frame has pose ``(rot, pos)``."""
        c = rot @ self.first_moment
        p = pos
        i_new = (
            rot @ self.inertia @ rot.T
            + self.mass * (p @ p * np.eye(3) - np.outer(p, p))
            - (np.outer(c, p) + np.outer(p, c) - 2.0 * (p @ c) * np.eye(3))
        )
        return _Inertia(self.mass, c + self.mass * p, i_new)

    def __add__(self, other: _Inertia) -> _Inertia:
        return _Inertia(
            self.mass + other.mass,
            self.first_moment + other.first_moment,
            self.inertia + other.inertia,
        )


def _physical_inertia(i_c: np.ndarray) -> bool:
    """Whether a rotational inertia about the centre of mass is a body's: principal moments
    ``≥ 0`` and each ``≤`` the sum of the other two (PyBullet's test; ``1e-9`` of the trace of
    slack for round-off, so a thin plate, ``I_z = I_x + I_y``, passes)."""
    ev = np.linalg.eigvalsh(i_c)
    slack = 1e-9 * max(float(np.trace(i_c)), 0.0)
    return bool(ev[0] >= -slack and ev[2] <= ev[0] + ev[1] + slack)


def read_urdf(path: str | os.PathLike) -> tuple[str, dict[str, str]]:
    """A URDF's ``<robot>`` as text the bundled parser reads, and its mimic joints.

    Parses the file's bytes (so an XML declaration with an encoding is fine; comments go);
    keeps the ``<link>`` (``<inertial>`` only), ``<joint>`` and ``<material>`` elements; fills
    a ``<limit>``'s missing ``effort`` / ``velocity`` with 0 (effort 0: no torque limit).

    Returns:
        ``(text, {mimic joint: the joint it mimics})``.

    Raises:
        ValueError: not XML, not a ``<robot>``, or a floating / planar joint (named).

    Examples:
        >>> import pybullet_data, os
        >>> text, mimic = read_urdf(os.path.join(pybullet_data.getDataPath(), "xarm",
        ...                                      "xarm6_with_gripper.urdf"))
        >>> sorted(set(mimic.values())), text.startswith("<robot")
        (['drive_joint'], True)
    """
    import xml.etree.ElementTree as ET

    with open(path, "rb") as f:
        data = f.read()
    try:
        root = ET.fromstring(data)
    except ET.ParseError as err:
        raise ValueError(f"URDF {os.fspath(path)!r} is not valid XML: {err}") from None
    if root.tag != "robot":
        raise ValueError(
            f"{os.fspath(path)!r} is not a URDF: its root element is <{root.tag}>, not <robot>"
        )
    for child in list(root):
        if child.tag not in ("link", "joint", "material"):
            root.remove(child)  # <gazebo>, <transmission>, ros2_control, xacro leftovers, ...
    for link in root.findall("link"):
        for el in list(link):
            if el.tag != "inertial":
                link.remove(el)  # <visual>, <collision> (meshes), <contact>, ...
    mimic = {}
    for joint in root.findall("joint"):
        name, kind = joint.get("name"), joint.get("type")
        if kind in ("floating", "planar"):
            raise ValueError(
                f"joint {name!r} of {os.fspath(path)!r} is {kind}: floating-base robots and "
                "planar joints are not supported (fixed-base trees of revolute, continuous, "
                "prismatic and fixed joints only)"
            )
        if kind not in (*MOVABLE, "fixed"):
            raise ValueError(
                f"joint {name!r} of {os.fspath(path)!r} has type {kind!r}: supported types are "
                f"{[*MOVABLE, 'fixed']}"
            )
        found = joint.find("mimic")
        if found is not None:
            mimic[name] = found.get("joint")
        for el in list(joint):
            if el.tag not in _JOINT_CHILDREN:
                joint.remove(el)  # <mimic>, <safety_controller>, <calibration>, ...
        limit = joint.find("limit")
        if limit is not None:
            limit.attrib.setdefault("effort", "0")
            limit.attrib.setdefault("velocity", "0")
    return ET.tostring(root, encoding="unicode"), mimic


def parse_urdf(
    path: str | os.PathLike,
    *,
    active_joints: Sequence[str | int] | None = None,
    locked_positions: Mapping[str | int, float] | None = None,
    payload_mass: float = 0.0,
    payload_link: str | None = None,
    payload_offset: Sequence[float] = (0.0, 0.0, 0.0),
    joint_damping: float | Sequence[float] | None = None,
) -> dict:
    """Parse a fixed-base URDF into :class:`RigidBodyModel`'s constructor arguments.

    Args:
        path: URDF file.
        active_joints: joints kept as state, by URDF name or by index among the movable joints
            (URDF order); ``None`` = every revolute/continuous/prismatic joint.
        locked_positions: ``{joint: position}`` for non-active joints (default ``0``).
        payload_mass: point mass (kg) rigidly attached to ``payload_link`` (pick-and-place).
        payload_link: link holding the payload; ``None`` = the unique leaf link.
        payload_offset: payload position in ``payload_link``'s frame (m).
        joint_damping: override of the URDF damping of the active joints (a scalar or
            ``[nq]``); the simulator must then be given the same values
            (``p.changeDynamics(..., jointDamping=d)``).

    Raises:
        ValueError: unknown joint/link names, unsupported joint types (floating, planar), an
            active mimic joint, negative payload mass, a file that is not a URDF.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"URDF path {path!r} does not exist")
    text, mimic = read_urdf(path)
    robot = URDF.from_xml_string(text)
    chain = pk.build_chain_from_urdf(text)  # kinematic tree (topology, joint order)
    payload_mass = float(payload_mass)
    if not payload_mass >= 0.0:
        raise ValueError(f"payload_mass must be >= 0, got {payload_mass!r}")
    offset = np.asarray(payload_offset, dtype=np.float64)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"payload_offset must be 3 finite numbers, got {payload_offset!r}")
    payload_offset = tuple(float(v) for v in offset)

    joints_by_child = {j.child: j for j in robot.joints}
    links = {link.name: link for link in robot.links}
    movable = [j.name for j in robot.joints if j.type in MOVABLE]
    bad = [j.name for j in robot.joints if j.type not in (*MOVABLE, "fixed")]
    if bad:
        raise ValueError(
            f"unsupported joint types for {bad}: only revolute/continuous/prismatic/fixed"
        )

    def resolve(j: str | int, what: str) -> str:
        if isinstance(j, (int, np.integer)) and not isinstance(j, bool):
            if not 0 <= int(j) < len(movable):
                raise ValueError(f"{what} index {j} out of range for {len(movable)} movable joints")
            return movable[int(j)]
        if j not in movable:
            raise ValueError(
                f"{what} {j!r} is not a movable joint of {path}; choose from {movable}"
            )
        return str(j)

    active = (
        movable if active_joints is None else [resolve(j, "active joint") for j in active_joints]
    )
    if len(set(active)) != len(active):
        raise ValueError(f"active_joints has duplicates: {active_joints!r}")
    mimics = {j: mimic[j] for j in active if j in mimic}
    if mimics:
        pairs = ", ".join(f"{k!r} mimics {v!r}" for k, v in mimics.items())
        raise ValueError(
            f"{path} has mimic joints ({pairs}), which the model does not support as active "
            "joints: leave them out of active_joints (they are then locked, at "
            f"locked_positions or 0); the other movable joints: "
            f"{[j for j in movable if j not in mimic]}"
        )
    locked_in = {resolve(k, "locked joint"): float(v) for k, v in (locked_positions or {}).items()}
    clash = set(locked_in) & set(active)
    if clash:
        raise ValueError(f"joints {sorted(clash)} are both active and locked")
    locked = {j: locked_in.get(j, 0.0) for j in movable if j not in active}

    # Depth-first traversal of the pk tree: PyBullet numbers joints in this order.
    root = chain._root
    order: list = []

    def walk(frame):
        for ch in frame.children:
            order.append(ch)
            walk(ch)

    walk(root)
    bullet_index = {fr.joint.name: k for k, fr in enumerate(order)}

    # Body index per link, pose of each link in its body's frame, merged inertia per body.
    body_of: dict[str, int] = {root.link.name: -1}
    pose_in_body: dict[str, tuple[np.ndarray, np.ndarray]] = {
        root.link.name: (np.eye(3), np.zeros(3))
    }
    names, types, parents, tree_r, tree_p, axes = [], [], [], [], [], []
    damping, effort, lower, upper, pb_idx = [], [], [], [], []
    for fr in order:
        joint = joints_by_child[fr.link.name]
        rot_o, pos_o = _pose(joint.origin)
        par_body = body_of[joint.parent]
        r_pb, p_pb = pose_in_body[joint.parent]
        rot = r_pb @ rot_o
        pos = p_pb + r_pb @ pos_o
        axis = np.asarray(
            joint.axis if joint.axis is not None else [1.0, 0.0, 0.0], dtype=np.float64
        )
        if joint.type != "fixed":
            axis = axis / np.linalg.norm(axis)
        if joint.name in active:
            body_of[fr.link.name] = len(names)
            pose_in_body[fr.link.name] = (np.eye(3), np.zeros(3))
            names.append(joint.name)
            types.append("prismatic" if joint.type == "prismatic" else "revolute")
            parents.append(par_body)
            tree_r.append(rot)
            tree_p.append(pos)
            axes.append(axis)
            d = joint.dynamics.damping if joint.dynamics is not None else None
            damping.append(float(d) if d else 0.0)
            lim = joint.limit
            eff = float(lim.effort) if lim is not None and lim.effort else math.inf
            effort.append(eff)
            if joint.type == "continuous" or lim is None or lim.lower is None:
                lower.append(-math.inf)
                upper.append(math.inf)
            else:
                lower.append(float(lim.lower))
                upper.append(float(lim.upper))
            pb_idx.append(bullet_index[joint.name])
        else:
            if joint.name in locked:
                val = locked[joint.name]
                if joint.type == "prismatic":
                    pos = pos + rot @ (axis * val)
                else:
                    rot = rot @ axis_angle_matrix(axis, val)
            body_of[fr.link.name] = par_body
            pose_in_body[fr.link.name] = (rot, pos)

    n = len(names)
    if n == 0:
        raise ValueError(f"no active joints: {path} has movable joints {movable}")
    if joint_damping is not None:
        d_arr = (
            np.broadcast_to(np.asarray(joint_damping, dtype=np.float64), (n,))
            if np.ndim(joint_damping) == 0
            else np.asarray(joint_damping, dtype=np.float64)
        )
        if d_arr.shape != (n,) or not np.all(np.isfinite(d_arr)) or np.any(d_arr < 0):
            raise ValueError(
                f"joint_damping must be a number or {n} numbers, finite and >= 0, "
                f"got {joint_damping!r}"
            )
        damping = [float(v) for v in d_arr]
    inertias = [_Inertia() for _ in range(n)]
    unphysical: list[str] = []
    for name, link in links.items():
        if name not in body_of:
            raise ValueError(f"link {name!r} is not connected to the root {root.link.name!r}")
        b = body_of[name]
        if b < 0 or link.inertial is None:
            continue
        ine = link.inertial
        r_i, p_i = _pose(ine.origin)
        t = ine.inertia
        i_c = np.array(
            [[t.ixx, t.ixy, t.ixz], [t.ixy, t.iyy, t.iyz], [t.ixz, t.iyz, t.izz]],
            dtype=np.float64,
        )
        if not _physical_inertia(i_c):
            unphysical.append(name)
            i_c = np.zeros((3, 3))  # as PyBullet does: the simulator is the reference
        local = _Inertia.at_point(float(ine.mass), p_i, r_i @ i_c @ r_i.T)
        inertias[b] = inertias[b] + local.moved(*pose_in_body[name])
    if unphysical:
        warnings.warn(
            f"{path}: the rotational inertia of links {unphysical} is not that of any body (a "
            "principal moment is negative or exceeds the sum of the other two); it is set to "
            "zero about their centre of mass, as PyBullet's URDF importer does",
            UserWarning,
            stacklevel=3,
        )
    if payload_mass > 0.0:
        if payload_link is None:
            leaves = [n_ for n_ in links if n_ not in {j.parent for j in robot.joints}]
            if len(leaves) != 1:
                raise ValueError(f"payload_link is required: the URDF has leaves {leaves}")
            payload_link = leaves[0]
        if payload_link not in body_of:
            raise ValueError(
                f"payload_link {payload_link!r} is not a link; choose from {list(links)}"
            )
        b = body_of[payload_link]
        if b >= 0:
            pt = _Inertia.at_point(
                payload_mass, np.asarray(payload_offset, float), np.zeros((3, 3))
            )
            inertias[b] = inertias[b] + pt.moved(*pose_in_body[payload_link])

    link_frames = {
        name: (body_of[name], *pose_in_body[name])
        for name in [root.link.name, *[fr.link.name for fr in order]]
    }
    return dict(
        joint_names=names,
        joint_types=types,
        parents=parents,
        tree_rotation=np.stack(tree_r),
        tree_translation=np.stack(tree_p),
        axes=np.stack(axes),
        mass=np.array([i.mass for i in inertias]),
        first_moment=np.stack([i.first_moment for i in inertias]),
        inertia=np.stack([i.inertia for i in inertias]),
        joint_damping=np.array(damping),
        effort_limits=np.array(effort),
        link_frames=link_frames,
        locked_positions=locked,
        pybullet_joint_indices=pb_idx,
        joint_lower=np.array(lower),
        joint_upper=np.array(upper),
        urdf_path=path,
        payload=(payload_mass, payload_link if payload_mass > 0.0 else None, payload_offset),
    )
