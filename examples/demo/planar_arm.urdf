<?xml version="1.0"?>
<!-- The demo task's robot: a planar two-link arm on a table (z up, the table plane is z = 0).
     Both joints turn about z, so the whole arm moves in the table plane; the simulator
     (internvla_training.sim) reads link lengths, position limits and velocity limits from this
     file, so the two can never disagree. Lengths in m, angles in rad, velocities in rad/s.
     The elbow's range is one-sided (it only bends counter-clockwise), which makes the inverse
     kinematics of a reachable point unique. -->
<robot name="planar_arm">
  <material name="slate"><color rgba="0.35 0.37 0.42 1"/></material>
  <material name="light_gray"><color rgba="0.88 0.88 0.88 1"/></material>

  <link name="base_link">
    <visual>
      <geometry><cylinder radius="0.05" length="0.05"/></geometry>
      <material name="slate"/>
    </visual>
  </link>

  <link name="upper_arm">
    <visual>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <geometry><box size="0.40 0.05 0.04"/></geometry>
      <material name="light_gray"/>
    </visual>
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.016" iyz="0" izz="0.016"/>
    </inertial>
  </link>

  <link name="forearm">
    <visual>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <geometry><box size="0.35 0.05 0.04"/></geometry>
      <material name="light_gray"/>
    </visual>
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0082" iyz="0" izz="0.0082"/>
    </inertial>
  </link>

  <link name="tool0"/>

  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.8" upper="2.4" velocity="1.2" effort="30"/>
  </joint>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.40 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.05" upper="2.8" velocity="1.5" effort="15"/>
  </joint>

  <joint name="tool_joint" type="fixed">
    <parent link="forearm"/>
    <child link="tool0"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>
</robot>
