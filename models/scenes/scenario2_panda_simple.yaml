# Scenario 2 of the paper (Sec. VIII-A, "Universality"): training a Franka Panda in a simple
# environment. A table with one tall block between the start and a larger, open target area
# (0.3 x 0.3 m, TCP pointing down, 0.25 m above the table) and a crate out of the way behind
# the target. Same start configuration as default.yaml (TCP at 0.4, -0.55, 0.4).
name: scenario2_panda_simple
frame_id: world
robot: panda
base_pose: {position: [0.0, 0.0, 0.0], orientation: [0.0, 0.0, 0.0, 1.0]}
safety_offset: 0.05
obstacles:
  - {name: table, center: [0.35, 0.0, -0.025], size: [1.3, 1.4, 0.05]}
  - {name: block, center: [0.50, -0.30, 0.20], size: [0.20, 0.12, 0.40]}
  - {name: crate, center: [0.25, 0.45, 0.10], size: [0.16, 0.20, 0.20]}
target_region:
  center: [0.50, 0.10, 0.25]
  size: [0.3, 0.3, 0.0]
  orientation: [1.0, 0.0, 0.0, 0.0]
  # TCP down, any yaw within ±45° about the tool axis: a top-down grasp of an object
  # lying at any heading up to 45° off the nominal one (a square part is symmetric under
  # 90° turns, so ±45° covers every heading of it).
  orientation_range: [0.0, 0.0, 0.7854]
start_configuration: [-0.349, 0.525, -0.821, -1.319, 0.378, 1.686, -0.358]
tolerances: {position: 0.02, orientation: 0.1}
