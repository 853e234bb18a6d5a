# Franka Emika Panda (example-robot-data's panda.urdf, collision meshes of franka_description).
name: panda
description: >-
  Franka Emika Panda, 7-DoF arm with the Franka Hand; fingers locked open (0.04 m each).
urdf: panda_description/urdf/panda.urdf
package_dirs: ["."]
base_frame: panda_link0
tcp_frame: panda_hand_tcp
joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
         panda_joint7]
locked_joints: {panda_finger_joint1: 0.04, panda_finger_joint2: 0.04}
# Franka's datasheet (Panda, "Limits in the joint space": q_ddot_max per joint).
acceleration_limits: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
acceleration_limits_source: >-
  Franka Control Interface documentation, robot and interface specifications, joint-space
  limits of the Panda: q_ddot_max = 15, 7.5, 10, 12.5, 15, 20, 20 rad/s^2.
# a_r: the collision meshes are unions of ~0.055 m-radius tubes; 0.065 m capsules around
# the segments below contain 100 % of their vertices and 98 % of points sampled evenly on
# their surfaces (worst point 0.074 m from a segment), over 200 random configurations,
# base link excluded (it is bolted to the table and never checked).
link_radius: 0.065
# Consolidated links (Sec. III-A): joint origins joined where the links are straight,
# plus short segments along the joint housings and across the hand. Each segment is rigid
# in one link (the 'to' point never moves relative to the 'from' frame).
segments:
  # link 1: base column -> shoulder (joint 2 origin), as in Sec. III-A. It starts 0.15 m
  # above the base plate (z = -0.183 in panda_link1), not at the base origin: the mounting
  # surface expanded by a_r + a_o (a_o < 0.085 m) would otherwise always overlap it.
  - {from: {frame: panda_link1, xyz: [0, 0, -0.183]}, to: {frame: panda_link2, xyz: [0, 0, 0]}}
  # shoulder housing along the joint-2 axis
  - {from: {frame: panda_link2, xyz: [0, 0, -0.075]}, to: {frame: panda_link2, xyz: [0, 0, 0.075]}}
  # upper arm: shoulder -> joint 3 origin, then the 0.0825 offset to the elbow (joint 4)
  - {from: {frame: panda_link2, xyz: [0, 0, 0]}, to: {frame: panda_link3, xyz: [0, 0, 0]}}
  - {from: {frame: panda_link3, xyz: [0, 0, 0]}, to: {frame: panda_link4, xyz: [0, 0, 0]}}
  # elbow housing along the joint-4 axis
  - {from: {frame: panda_link4, xyz: [0, 0, -0.06]}, to: {frame: panda_link4, xyz: [0, 0, 0.06]}}
  # elbow -> forearm start (the -0.0825 offset), forearm -> wrist (joint 5/6 origin)
  - {from: {frame: panda_link4, xyz: [0, 0, 0]}, to: {frame: panda_link4, xyz: [-0.0825, 0.03, 0]}}
  - {from: {frame: panda_link4, xyz: [-0.0825, 0.03, 0]}, to: {frame: panda_link5, xyz: [0, 0, 0]}}
  - {from: {frame: panda_link5, xyz: [0, 0.04, -0.19]}, to: {frame: panda_link5, xyz: [0, 0.075, 0]}}
  # wrist housing along the joint-6 axis
  - {from: {frame: panda_link6, xyz: [0, 0, -0.075]}, to: {frame: panda_link6, xyz: [0, 0, 0.0]}}
  # wrist -> joint 7 origin (0.088 offset), flange axis -> TCP, across the hand
  - {from: {frame: panda_link6, xyz: [0, 0, 0]}, to: {frame: panda_link7, xyz: [0, 0, 0]}}
  - {from: {frame: panda_link7, xyz: [0, 0, -0.03]}, to: {frame: panda_hand_tcp, xyz: [0, 0, 0]}}
  - {from: {frame: panda_hand, xyz: [0, -0.06, 0.02]}, to: {frame: panda_hand, xyz: [0, 0.06, 0.02]}}
  # hull faces of the L-shaped links 1-4 (their collision meshes are convex hulls of
  # a link body and a joint housing): one diagonal each
  - {from: {frame: panda_link1, xyz: [0, 0, -0.137]}, to: {frame: panda_link1, xyz: [0, -0.074, 0]}}
  - {from: {frame: panda_link2, xyz: [0, -0.139, 0]}, to: {frame: panda_link2, xyz: [0, 0, 0.074]}}
  - {from: {frame: panda_link3, xyz: [0, 0, -0.066]}, to: {frame: panda_link3, xyz: [0.0825, 0.056, 0]}}
  - {from: {frame: panda_link4, xyz: [0, 0, 0.056]}, to: {frame: panda_link4, xyz: [-0.0825, 0.069, 0]}}
collision: meshes
# Modified DH (Craig, the paper's Eq. 3.1): T_i^{i-1} = RotX(alpha_i) TransX(a_i)
# RotZ(q_i + theta_offset_i) TransZ(d_i); frames 1..7 coincide with panda_link1..7, and the
# fixed flange row gives panda_link8. Source: Franka documentation, "Denavit-Hartenberg
# parameters" of the Panda.
dh:
  convention: modified
  a: [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088]
  d: [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0]
  alpha_deg: [0.0, -90.0, 90.0, 90.0, -90.0, 90.0, 90.0]
  theta_offset_deg: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  flange: {a: 0.0, d: 0.107, alpha_deg: 0.0, theta_offset_deg: 0.0}
