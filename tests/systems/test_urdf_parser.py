"""URDF parsing of real files: every fixed-base arm in pybullet_data against PyBullet's inverse
dynamics and mass matrix; XML declarations, comments, extensions and meshes; refused joints."""

import math
import os
import re
import warnings

import numpy as np
import pybullet as p
import pybullet_data
import pytest
import torch

from torchrl_veronica.systems import RigidBodyModel

DATA = pybullet_data.getDataPath()

PANDA_ARM = [f"panda_joint{k}" for k in range(1, 8)]
XARM = [f"joint{k}" for k in range(1, 7)]
XARM_MIMIC = [
    "left_finger_joint",
    "left_inner_knuckle_joint",
    "right_outer_knuckle_joint",
    "right_finger_joint",
    "right_inner_knuckle_joint",
]
# Every fixed-base arm URDF of pybullet_data (and the fixed-base chains beside them), with the
# active joints and locked positions used: the mimic joints (gripper fingers) locked, off zero.
# UNPHYSICAL: the links whose inertia violates the triangle inequality, which PyBullet zeroes
# ("Bad inertia tensor properties, setting inertia to zero for link: ...") and so must the model.
UNPHYSICAL = {
    "xarm/xarm6_robot.urdf": ["link2", "link3"],
    "xarm/xarm6_robot_white.urdf": ["link2", "link3"],
    "xarm/xarm6_with_gripper.urdf": ["link2", "link3"],
    "TwoJointRobot_w_fixedJoints.urdf": ["link_1", "link_2"],
    "TwoJointRobot_wo_fixedJoints.urdf": ["link_1", "link_2"],
}
ARMS = {
    "kuka_iiwa/model.urdf": {},
    "kuka_iiwa/model_for_sdf.urdf": {},  # its meshes are missing: PyBullet loads it without
    "kuka_iiwa/model_vr_limits.urdf": {},
    "kuka_iiwa/model_free_base.urdf": {},  # the same arm, a 0.1 kg base: fixed here
    "franka_panda/panda.urdf": {
        "active_joints": [*PANDA_ARM, "panda_finger_joint1"],
        "locked_positions": {"panda_finger_joint2": 0.02},
    },
    "xarm/xarm6_robot.urdf": {},  # starts with <?xml ... encoding="utf-8"?>, has <transmission>
    "xarm/xarm6_robot_white.urdf": {},
    "xarm/xarm6_with_gripper.urdf": {
        "active_joints": [*XARM, "drive_joint"],
        "locked_positions": dict.fromkeys(XARM_MIMIC, 0.3),
    },
    "pendulum5.urdf": {},
    "TwoJointRobot_w_fixedJoints.urdf": {},
    "TwoJointRobot_wo_fixedJoints.urdf": {},
}


def _without_geometry(urdf, tmp_path):
    """A copy of ``urdf`` without ``<visual>`` / ``<collision>`` (for PyBullet, whose loader
    fails on a missing mesh file)."""
    with open(urdf, encoding="utf-8") as f:
        text = re.sub(r"<(visual|collision)\b.*?</\1>", "", f.read(), flags=re.S)
    out = tmp_path / os.path.basename(urdf)
    out.write_text(text)
    return str(out)


@pytest.mark.parametrize("name", list(ARMS))
def test_inverse_dynamics_and_mass_matrix_match_pybullet(name, tmp_path):
    """τ = RNEA(q, q̇, q̈) and H(q) of the active joints equal PyBullet's (all movable joints,
    the locked ones at their positions at rest) at random states."""
    urdf = os.path.join(DATA, name)
    opts = ARMS[name]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = RigidBodyModel.from_urdf(urdf, **opts).double()
    said = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    if name in UNPHYSICAL:
        assert len(said) == 1 and f"links {UNPHYSICAL[name]}" in said[0], said
    else:
        assert not said, said
    rng = np.random.default_rng(0)
    n = 4
    q = rng.uniform(-1.5, 1.5, (n, model.nq))
    qd = rng.uniform(-2.0, 2.0, (n, model.nq))
    qdd = rng.uniform(-4.0, 4.0, (n, model.nq))
    reference = _without_geometry(urdf, tmp_path) if "for_sdf" in name else urdf
    cid = p.connect(p.DIRECT)
    try:
        rid = p.loadURDF(
            reference, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid
        )
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        info = [p.getJointInfo(rid, j, physicsClientId=cid) for j in range(p.getNumJoints(rid))]
        dofs = [i[0] for i in info if i[2] != p.JOINT_FIXED]
        names = {i[0]: i[1].decode() for i in info}
        where = [dofs.index(j) for j in model.pybullet_joint_indices]
        assert [names[j] for j in model.pybullet_joint_indices] == model.joint_names
        locked = opts.get("locked_positions", {})
        tau_ref, h_ref = [], []
        for k in range(n):
            qf = np.array([float(locked.get(names[j], 0.0)) for j in dofs])
            qdf, qddf = np.zeros(len(dofs)), np.zeros(len(dofs))
            qf[where], qdf[where], qddf[where] = q[k], qd[k], qdd[k]
            args = (qf.tolist(), qdf.tolist(), qddf.tolist())
            tau = p.calculateInverseDynamics(rid, *args, physicsClientId=cid)
            h = np.array(p.calculateMassMatrix(rid, qf.tolist(), physicsClientId=cid))
            tau_ref.append(np.asarray(tau)[where])
            h_ref.append(h[np.ix_(where, where)])
    finally:
        p.disconnect(cid)
    q, qd, qdd = (torch.tensor(a) for a in (q, qd, qdd))
    tau = model.inverse_dynamics(q, qd, qdd)
    torch.testing.assert_close(tau, torch.tensor(np.array(tau_ref)), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(
        model.mass_matrix(q), torch.tensor(np.array(h_ref)), rtol=1e-9, atol=1e-9
    )
    assert float(tau.abs().max()) > 1.0  # not a trivially zero comparison


PENDULUM = """<?xml version="1.0" encoding="utf-8"?>
<!-- a pendulum as exported by a CAD tool: declaration, comments, extensions, meshes -->
<robot name="pendulum" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
  <link name="base"/>
  <link name="arm">
    <!-- hanging: the centre of mass 0.5 m below the joint -->
    <inertial>
      <origin xyz="0 0 -0.5"/>
      <mass value="2.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.02"/>
    </inertial>
    <visual><geometry><mesh filename="package://nowhere/arm.dae"/></geometry>
      <material name="grey"/></visual>
    <collision><geometry><mesh filename="meshes/arm.stl" scale="1 1 1"/></geometry></collision>
    <contact><lateral_friction value="1"/></contact>
  </link>
  <link name="finger"/>
  <joint name="swing" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>
    <limit effort="7.5" lower="-3" upper="3"/>
    <safety_controller soft_lower_limit="-2.9" soft_upper_limit="2.9" k_velocity="1"/>
  </joint>
  <joint name="grip" type="prismatic">
    <parent link="arm"/><child link="finger"/><axis xyz="1 0 0"/>
    <limit effort="1" velocity="1" lower="0" upper="0.1"/>
    <mimic joint="swing" multiplier="0.01"/>
  </joint>
  <transmission name="t1"><type>transmission_interface/SimpleTransmission</type>
    <joint name="swing"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="m1"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <gazebo reference="arm"><material>Gazebo/Grey</material></gazebo>
  <gazebo><plugin name="ros_control" filename="libgazebo_ros_control.so"/></gazebo>
</robot>
"""


def test_a_cad_export_parses_to_the_hand_pendulum(tmp_path):
    """An exported URDF with an encoding declaration, comments, materials, meshes, <contact>,
    <gazebo>, <transmission>, a <limit> without velocity and a locked mimic joint: its
    inverse dynamics is the pendulum's by hand, τ = (I_yy + m l²) q̈ + m g l sin q."""
    path = tmp_path / "pendulum.urdf"
    path.write_bytes(PENDULUM.encode("utf-8"))
    model = RigidBodyModel.from_urdf(path, active_joints=["swing"]).double()
    assert model.joint_names == ["swing"]
    q = torch.tensor([[0.3], [-1.2], [2.0]], dtype=torch.float64)
    qd = torch.tensor([[1.0], [-0.5], [0.0]], dtype=torch.float64)
    qdd = torch.tensor([[0.7], [2.0], [-1.0]], dtype=torch.float64)
    m, l, i_yy, g = 2.0, 0.5, 0.03, 9.81
    want = (i_yy + m * l * l) * qdd + m * g * l * torch.sin(q)
    torch.testing.assert_close(model.inverse_dynamics(q, qd, qdd), want, rtol=1e-12, atol=1e-12)
    assert model.effort_limits.tolist() == [7.5]
    # a UTF-16 file with its declaration reads the same
    utf16 = tmp_path / "pendulum16.urdf"
    utf16.write_bytes(PENDULUM.replace("utf-8", "utf-16").encode("utf-16"))
    again = RigidBodyModel.from_urdf(utf16, active_joints=["swing"]).double()
    torch.testing.assert_close(again.inverse_dynamics(q, qd, qdd), want, rtol=1e-12, atol=1e-12)
    assert math.isclose(float(again.mass_matrix(q[:1])[0, 0, 0]), i_yy + m * l * l)


def test_an_inertia_no_body_has_is_zeroed_as_pybullet_does(tmp_path):
    """I_yy = 0.05 > I_xx + I_zz = 0.04: no body has it; PyBullet zeroes it, so the model
    does, with a warning naming the link: τ = m l² q̈ + m g l sin q."""
    path = tmp_path / "bad.urdf"
    path.write_text(PENDULUM.replace('iyy="0.03"', 'iyy="0.05"'))
    with pytest.warns(UserWarning, match=r"links \['arm'\] is not that of any body"):
        model = RigidBodyModel.from_urdf(path, active_joints=["swing"]).double()
    q = torch.tensor([[0.3], [-1.2]], dtype=torch.float64)
    qdd = torch.tensor([[0.7], [2.0]], dtype=torch.float64)
    m, l, g = 2.0, 0.5, 9.81
    want = m * l * l * qdd + m * g * l * torch.sin(q)
    got = model.inverse_dynamics(q, torch.zeros_like(q), qdd)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)


def test_refused_urdfs_name_the_problem(tmp_path):
    path = tmp_path / "pendulum.urdf"
    path.write_text(PENDULUM)
    with pytest.raises(ValueError, match=r"mimic joints \('grip' mimics 'swing'\).*\['swing'\]"):
        RigidBodyModel.from_urdf(path)  # default: every movable joint, the mimic one too
    with pytest.raises(ValueError, match=r"'panda_finger_joint2' mimics 'panda_finger_joint1'"):
        RigidBodyModel.from_urdf(os.path.join(DATA, "franka_panda", "panda.urdf"))
    floating = tmp_path / "floating.urdf"
    floating.write_text(
        PENDULUM.replace(
            '<joint name="swing" type="revolute">', '<joint name="swing" type="floating">'
        )
    )
    with pytest.raises(ValueError, match=r"joint 'swing' .* is floating: floating-base robots"):
        RigidBodyModel.from_urdf(floating, active_joints=[])
    with pytest.raises(ValueError, match=r"joint 'neck' .* type 'spherical': supported types"):
        RigidBodyModel.from_urdf(os.path.join(DATA, "spherical_joint_limit.urdf"))
    sdf = tmp_path / "model.urdf"
    sdf.write_text('<?xml version="1.0"?><sdf version="1.6"><model name="m"/></sdf>')
    with pytest.raises(ValueError, match=r"not a URDF: its root element is <sdf>"):
        RigidBodyModel.from_urdf(sdf)
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(ValueError, match=r"broken.urdf' is not valid XML"):
        RigidBodyModel.from_urdf(broken)
