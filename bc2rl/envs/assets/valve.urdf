<?xml version="1.0"?>
<!--
  The thesis's T valve: two hollow cylinders in a T. The crossbar is the axle, along the world Y
  axis; the stem is the handle, radial, pointing up (+z) at joint angle 0. A positive angle turns
  the handle toward +x, away from the robot. The base link's origin is the axle centre; a stand
  beside the arm's plane carries it down to the plate. The base is fixed; the joint turns freely
  (bc2rl disables PyBullet's default motor and applies friction and damping itself). The handle is
  balanced about the axle (centre of mass on it), so only contact, friction and damping move it.
-->
<robot name="valve">
  <material name="brass"><color rgba="0.78 0.6 0.25 1"/></material>
  <material name="steel"><color rgba="0.5 0.52 0.56 1"/></material>
  <material name="red"><color rgba="0.8 0.15 0.12 1"/></material>

  <link name="stand">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0.065 -0.09"/><geometry><box size="0.03 0.012 0.18"/></geometry><material name="steel"/></visual>
    <visual><origin xyz="0 0.065 -0.18"/><geometry><box size="0.10 0.08 0.006"/></geometry><material name="steel"/></visual>
    <collision><origin xyz="0 0.065 -0.09"/><geometry><box size="0.03 0.012 0.18"/></geometry></collision>
  </link>

  <joint name="valve_joint" type="continuous">
    <parent link="stand"/><child link="handle"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <link name="handle">
    <inertial><origin xyz="0 0 0"/><mass value="0.05"/>
      <inertia ixx="3e-5" ixy="0" ixz="0" iyy="3e-5" iyz="0" izz="1e-5"/></inertial>
    <!-- crossbar: the axle, along y -->
    <visual><origin xyz="0 0 0" rpy="1.5707963 0 0"/><geometry><cylinder radius="0.012" length="0.12"/></geometry><material name="brass"/></visual>
    <collision><origin xyz="0 0 0" rpy="1.5707963 0 0"/><geometry><cylinder radius="0.012" length="0.12"/></geometry></collision>
    <!-- stem: the handle, radial, 0.04 m long; the grip point lies on its axis near the tip -->
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.007" length="0.04"/></geometry><material name="red"/></visual>
    <collision><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.007" length="0.04"/></geometry></collision>
  </link>
</robot>
