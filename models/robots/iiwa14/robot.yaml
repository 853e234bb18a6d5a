# KUKA LBR iiwa 14 R820, model written from KUKA's published kinematics (see the URDF header).
name: iiwa14
description: >-
  KUKA LBR iiwa 14 R820, 7-DoF arm; primitive collision geometry (cylinders + spheres),
  TCP at the media flange (no tool).
urdf: iiwa14_description/urdf/iiwa14.urdf
package_dirs: ["."]
base_frame: iiwa_link_0
tcp_frame: iiwa_tcp
joints: [iiwa_joint_1, iiwa_joint_2, iiwa_joint_3, iiwa_joint_4, iiwa_joint_5, iiwa_joint_6,
         iiwa_joint_7]
locked_joints: {}
# KUKA publishes no joint acceleration limits for the iiwa. Assumption: each joint reaches
# its published maximum speed (85, 85, 100, 75, 130, 135, 135 deg/s) in 0.2 s,
# i.e. a_max = v_max / 0.2 s (rounded to 0.01 rad/s^2).
acceleration_limits: [7.42, 7.42, 8.73, 6.54, 11.34, 11.78, 11.78]
acceleration_limits_source: >-
  Not published by KUKA; assumed v_max / 0.2 s from the LBR iiwa 14 R820 speed data.
# a_r: the link cylinders and joint spheres of the URDF have radius <= 0.07 m and are
# centred on the segments below, so 0.07 m capsules contain all of them (base excluded).
link_radius: 0.07
# Consolidated links (Sec. III-A): joint 1 -> shoulder (joints 1+2), shoulder -> elbow
# (3+4), elbow -> wrist (5+6), wrist -> TCP (7 + flange). All joint origins lie on the
# joint axes, so each segment is rigid in its 'from' link. The first one starts at joint 1
# (0.1575 m above the base plate), clear of the mounting surface expanded by a_r + a_o.
segments:
  - {from: {frame: iiwa_link_1, xyz: [0, 0, 0]}, to: {frame: iiwa_link_2, xyz: [0, 0, 0]}}
  - {from: {frame: iiwa_link_2, xyz: [0, 0, 0]}, to: {frame: iiwa_link_4, xyz: [0, 0, 0]}}
  - {from: {frame: iiwa_link_4, xyz: [0, 0, 0]}, to: {frame: iiwa_link_6, xyz: [0, 0, 0]}}
  - {from: {frame: iiwa_link_6, xyz: [0, 0, 0]}, to: {frame: iiwa_tcp, xyz: [0, 0, 0]}}
collision: meshes   # the URDF's collision geometry (primitives here)
# Standard DH: T_i^{i-1} = RotZ(q_i + theta_offset_i) TransZ(d_i) TransX(a_i) RotX(alpha_i).
# Frame 0 = iiwa_link_0, frame 7 = the media flange (iiwa_link_ee, = iiwa_tcp); the
# intermediate DH frames sit at the shoulder, elbow and wrist, not at the URDF link frames.
dh:
  convention: standard
  a: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  d: [0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126]
  alpha_deg: [-90.0, 90.0, 90.0, -90.0, -90.0, 90.0, 0.0]
  theta_offset_deg: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
