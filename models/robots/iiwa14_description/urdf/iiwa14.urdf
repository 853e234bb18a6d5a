<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820, kinematic/collision model written for URPlanner from KUKA's
  published data (LBR iiwa 7 R800 / 14 R820 specification):
    d_bs = 0.360 m (0.1575 + 0.2025), d_se = 0.420 m (0.2045 + 0.2155),
    d_ew = 0.400 m (0.1845 + 0.2155), d_wf = 0.126 m (0.081 + 0.045 to the media flange);
    axis ranges +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg;
    max. speeds 85, 85, 100, 75, 130, 135, 135 deg/s; max. torques 320, 320, 176, 176, 110,
    40, 40 Nm.
  Joint frames follow the iiwa_description convention: all link frames are parallel to the
  base frame at q = 0 (arm straight up), joint axes z, y, z, -y, z, y, z.
  Collision geometry: one cylinder per link from its joint to the next joint (radius 0.05 to
  0.10 m), plus spheres around the y-axis joints 2, 4, 6.  Inertials: masses as in the
  public iiwa_stack iiwa14 description, solid-cylinder inertia tensors (approximate; only
  there so that dynamics-aware parsers load the model).
  iiwa_link_ee is the media flange; iiwa_tcp coincides with it (no tool mounted).
-->
<robot name="iiwa14">
  <link name="iiwa_link_0">
    <inertial>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.0228359" ixy="0" ixz="0" iyy="0.0228359" iyz="0" izz="0.025"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.1575"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1" length="0.1575"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="1.483530" effort="320"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_1">
    <inertial>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0185688" ixy="0" ixz="0" iyy="0.0185688" iyz="0" izz="0.0098"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2025"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2025"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" velocity="1.483530" effort="320"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_2">
    <inertial>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0188401" ixy="0" ixz="0" iyy="0.0188401" iyz="0" izz="0.0098"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2045"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2045"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="1.745329" effort="176"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_3">
    <inertial>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.0152851" ixy="0" ixz="0" iyy="0.0152851" iyz="0" izz="0.00735"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2155"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2155"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.094395" upper="2.094395" velocity="1.308997" effort="176"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_4">
    <inertial>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0109666" ixy="0" ixz="0" iyy="0.0109666" iyz="0" izz="0.006615"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.1845"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.1845"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="2.268928" effort="110"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_5">
    <inertial>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.00837466" ixy="0" ixz="0" iyy="0.00837466" iyz="0" izz="0.00359125"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.2155"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.2155"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094395" upper="2.094395" velocity="2.356194" effort="40"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_6">
    <inertial>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.0028854" ixy="0" ixz="0" iyy="0.0028854" iyz="0" izz="0.0038025"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.0810"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.065"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.04050" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.0810"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326" upper="3.054326" velocity="2.356194" effort="40"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="iiwa_link_7">
    <inertial>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000238125" ixy="0" ixz="0" iyy="0.000238125" iyz="0" izz="0.000375"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.0450"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.02250" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.0450"/></geometry>
    </visual>
  </link>
  <joint name="iiwa_joint_ee" type="fixed">
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_link_ee"/>
  <joint name="iiwa_tcp_joint" type="fixed">
    <parent link="iiwa_link_ee"/>
    <child link="iiwa_tcp"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_tcp"/>
</robot>
