<?xml version="1.0"?>
<!--
  ROBOTIS OpenManipulator-X (RM-X52-TNM), written for bc2rl from ROBOTIS's published dimensions.
  Joint origins, limits and link masses follow ROBOTIS's figures; collision and visual shapes are
  simple primitives. The tool point (end_effector_link) sits 0.126 m beyond joint4, so the reach
  from the joint2 axis at full extension is 0.380 m. Inertias are those of uniform boxes.
  The fingers' inner faces meet at y = 0 when the gripper is closed (joint value -0.010).
-->
<robot name="open_manipulator_x">
  <material name="grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="dark"><color rgba="0.12 0.12 0.12 1"/></material>

  <link name="link1">
    <inertial><origin xyz="0 0 0.01"/><mass value="0.0791"/>
      <inertia ixx="3.4e-5" ixy="0" ixz="0" iyy="3.4e-5" iyz="0" izz="5.3e-5"/></inertial>
    <visual><origin xyz="0.012 0 0.0085"/><geometry><box size="0.09 0.07 0.017"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0.012 0 0.0085"/><geometry><box size="0.09 0.07 0.017"/></geometry></collision>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.012 0 0.017" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="4.1" velocity="4.8"/>
  </joint>

  <link name="link2">
    <inertial><origin xyz="0 0 0.03"/><mass value="0.0984"/>
      <inertia ixx="3.9e-5" ixy="0" ixz="0" iyy="3.9e-5" iyz="0" izz="2.0e-5"/></inertial>
    <visual><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.02" length="0.06"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.028"/><geometry><cylinder radius="0.02" length="0.05"/></geometry></collision>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0.0595" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="4.1" velocity="4.8"/>
  </joint>

  <link name="link3">
    <inertial><origin xyz="0.012 0 0.064"/><mass value="0.1385"/>
      <inertia ixx="2.0e-4" ixy="0" ixz="0" iyy="2.0e-4" iyz="0" izz="2.1e-5"/></inertial>
    <visual><origin xyz="0.012 0 0.064" rpy="0 0.1853 0"/><geometry><box size="0.028 0.028 0.13"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0.012 0 0.066" rpy="0 0.1853 0"/><geometry><box size="0.026 0.026 0.10"/></geometry></collision>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.024 0 0.128" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.4" effort="4.1" velocity="4.8"/>
  </joint>

  <link name="link4">
    <inertial><origin xyz="0.062 0 0"/><mass value="0.1327"/>
      <inertia ixx="1.8e-5" ixy="0" ixz="0" iyy="1.8e-4" iyz="0" izz="1.8e-4"/></inertial>
    <visual><origin xyz="0.062 0 0"/><geometry><box size="0.124 0.028 0.028"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0.062 0 0"/><geometry><box size="0.09 0.026 0.026"/></geometry></collision>
  </link>

  <joint name="joint4" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.124 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.7" upper="1.97" effort="4.1" velocity="4.8"/>
  </joint>

  <link name="link5">
    <inertial><origin xyz="0.04 0 0"/><mass value="0.1433"/>
      <inertia ixx="3.0e-5" ixy="0" ixz="0" iyy="7.0e-5" iyz="0" izz="7.0e-5"/></inertial>
    <visual><origin xyz="0.045 0 0"/><geometry><box size="0.07 0.05 0.03"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0.05 0 0"/><geometry><box size="0.05 0.05 0.03"/></geometry></collision>
  </link>

  <joint name="gripper" type="prismatic">
    <parent link="link5"/><child link="gripper_link"/>
    <origin xyz="0.0817 0.021 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.010" upper="0.019" effort="10" velocity="4.8"/>
  </joint>

  <link name="gripper_link">
    <inertial><origin xyz="0.022 0 0"/><mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
    <visual><origin xyz="0.022 0 0"/><geometry><box size="0.0443 0.022 0.02"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0.022 0 0"/><geometry><box size="0.0443 0.022 0.02"/></geometry></collision>
  </link>

  <joint name="gripper_sub" type="prismatic">
    <parent link="link5"/><child link="gripper_link_sub"/>
    <origin xyz="0.0817 -0.021 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-0.010" upper="0.019" effort="10" velocity="4.8"/>
  </joint>

  <link name="gripper_link_sub">
    <inertial><origin xyz="0.022 0 0"/><mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
    <visual><origin xyz="0.022 0 0"/><geometry><box size="0.0443 0.022 0.02"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0.022 0 0"/><geometry><box size="0.0443 0.022 0.02"/></geometry></collision>
  </link>

  <joint name="end_effector_joint" type="fixed">
    <parent link="link5"/><child link="end_effector_link"/>
    <origin xyz="0.126 0 0" rpy="0 0 0"/>
  </joint>

  <link name="end_effector_link">
    <inertial><mass value="0.0001"/><inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial>
  </link>
</robot>
