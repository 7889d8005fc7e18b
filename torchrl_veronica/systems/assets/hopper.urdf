<?xml version="1.0"?>
<!-- Planar single-leg hopper (torchrl_veronica.systems.hopper documents every number).
     A planar floating base as three joints from a fixed world link (slide_x, slide_z: prismatic;
     pitch: continuous about y), a torso, a leg with hip and knee (revolute about y, torque
     controlled), a foot fixed to the shank with two contact spheres (heel, toe), the only
     collision shapes. -->
<robot name="veronica_hopper">
  <link name="world"/>
  <link name="slider_x">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="slider_z">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="torso">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.0325" ixy="0" ixz="0" iyy="0.0325" iyz="0" izz="0.005"/>
    </inertial>
    <visual>
      <geometry><box size="0.1 0.1 0.35"/></geometry>
    </visual>
  </link>
  <link name="thigh">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0075" ixy="0" ixz="0" iyy="0.0075" iyz="0" izz="0.0002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.02" length="0.3"/></geometry>
    </visual>
  </link>
  <link name="shank">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0045" ixy="0" ixz="0" iyy="0.0045" iyz="0" izz="0.0001"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.015" length="0.3"/></geometry>
    </visual>
  </link>
  <link name="foot">
    <inertial>
      <origin xyz="0.06 0 -0.03" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0.06 0 -0.03" rpy="0 0 0"/>
      <geometry><box size="0.24 0.05 0.02"/></geometry>
    </visual>
  </link>
  <link name="heel">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>

    <collision>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <link name="toe">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>

    <collision>
      <geometry><sphere radius="0.02"/></geometry>
    </collision>
  </link>
  <joint name="slide_x" type="prismatic">
    <parent link="world"/>
    <child link="slider_x"/>
    <axis xyz="1 0 0"/>
    <limit lower="1.0" upper="-1.0" effort="0" velocity="1000"/>
  </joint>
  <joint name="slide_z" type="prismatic">
    <parent link="slider_x"/>
    <child link="slider_z"/>
    <axis xyz="0 0 1"/>
    <limit lower="1.0" upper="-1.0" effort="0" velocity="1000"/>
  </joint>
  <joint name="pitch" type="continuous">
    <parent link="slider_z"/>
    <child link="torso"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="hip" type="revolute">
    <parent link="torso"/>
    <child link="thigh"/>
    <origin xyz="0 0 -0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="1.0" upper="-1.0" effort="60" velocity="1000"/>
  </joint>
  <joint name="knee" type="revolute">
    <parent link="thigh"/>
    <child link="shank"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="1.0" upper="-1.0" effort="60" velocity="1000"/>
  </joint>
  <joint name="ankle" type="fixed">
    <parent link="shank"/>
    <child link="foot"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/>
  </joint>
  <joint name="heel_joint" type="fixed">
    <parent link="foot"/>
    <child link="heel"/>
    <origin xyz="-0.06 0 -0.04" rpy="0 0 0"/>
  </joint>
  <joint name="toe_joint" type="fixed">
    <parent link="foot"/>
    <child link="toe"/>
    <origin xyz="0.18 0 -0.04" rpy="0 0 0"/>
  </joint>
</robot>
