# Scenario 1 of the paper (Sec. VIII-A, "Universality"): training a KUKA LBR iiwa 14 R820.
# The arm stands on a table; the target area (TCP pointing down, 0.2 x 0.2 m at 0.22 m
# above the table) is closed in by a back wall, two side blocks and a low front bar. The
# start pose holds the TCP above the table to the right of the cell, so the straight
# joint-space motion to the target sweeps through the right block.
name: scenario1_kuka
frame_id: world
robot: iiwa14
base_pose: {position: [0.0, 0.0, 0.0], orientation: [0.0, 0.0, 0.0, 1.0]}
safety_offset: 0.05
obstacles:
  - {name: table, center: [0.35, 0.0, -0.025], size: [1.4, 1.5, 0.05]}
  - {name: back_wall, center: [0.95, 0.0, 0.30], size: [0.04, 0.9, 0.60]}
  - {name: block_left, center: [0.60, 0.34, 0.15], size: [0.30, 0.10, 0.30]}
  - {name: block_right, center: [0.60, -0.34, 0.20], size: [0.30, 0.10, 0.40]}
  - {name: front_bar, center: [0.34, 0.0, 0.08], size: [0.04, 0.58, 0.16]}
target_region:
  center: [0.60, 0.0, 0.22]
  size: [0.2, 0.2, 0.0]
  orientation: [1.0, 0.0, 0.0, 0.0]
  # TCP down, any yaw within ±45° about the tool axis (as the default scene: a top-down
  # grasp of a part at any heading; a square part is symmetric under 90° turns).
  orientation_range: [0.0, 0.0, 0.7854]
start_configuration: [-1.2, 0.6, 0.0, -1.2, 0.0, 1.2, 0.0]
tolerances: {position: 0.02, orientation: 0.1}
