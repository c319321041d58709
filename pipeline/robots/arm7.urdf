<?xml version="1.0"?>
<!-- Kinematics-only model of a 7-DoF arm with the link lengths, joint limits and joint speed limits
     of the KUKA LBR iiwa 14 R820 (KUKA "LBR iiwa" specification: shoulder 0.36 m above the base,
     upper arm 0.42 m, forearm 0.40 m, flange 0.126 m past the wrist; limits +-170/120/170/120/170/120/175 deg,
     speeds 85/85/100/75/130/135/135 deg/s). Every joint axis is a z or y axis of its link frame, the arm
     pointing up in the zero posture. "hand" is a tool point 0.10 m past the flange, where the ball is held.
     No meshes or inertias: for kinematics (inverse kinematics, forward kinematics, Jacobians) only; each link
     is drawn as a cylinder from its joint to the next (visual geometry for Foxglove and RViz), the flange as a box
     and the held ball as a sphere. -->
<robot name="throwing_arm_7dof">
  <material name="orange"><color rgba="1.0 0.45 0.1 1.0"/></material>
  <material name="dark"><color rgba="0.25 0.25 0.28 1.0"/></material>
  <material name="ball"><color rgba="0.95 0.95 0.2 1.0"/></material>
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.1575"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <link name="link_1">
    <visual>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.2025"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" effort="100" velocity="1.483530"/>
  </joint>
  <link name="link_2">
    <visual>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2045"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" effort="100" velocity="1.483530"/>
  </joint>
  <link name="link_3">
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.2155"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" effort="100" velocity="1.745329"/>
  </joint>
  <link name="link_4">
    <visual>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1845"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.094395" upper="2.094395" effort="100" velocity="1.308997"/>
  </joint>
  <link name="link_5">
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.2155"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" effort="100" velocity="2.268928"/>
  </joint>
  <link name="link_6">
    <visual>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.081"/></geometry>
      <material name="orange"/>
    </visual>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" effort="100" velocity="2.356194"/>
  </joint>
  <link name="link_7">
    <visual>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <joint name="joint_7" type="revolute">
    <parent link="link_6"/>
    <child link="link_7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" effort="100" velocity="2.356194"/>
  </joint>
  <link name="flange">
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.05 0.09 0.10"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <joint name="flange_joint" type="fixed">
    <parent link="link_7"/>
    <child link="flange"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="hand">
    <visual>
      <geometry><sphere radius="0.035"/></geometry>
      <material name="ball"/>
    </visual>
  </link>
  <joint name="hand_joint" type="fixed">
    <parent link="flange"/>
    <child link="hand"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
  </joint>
</robot>
