# Scenario 3 of the paper (Sec. VIII-A, "Universality"): training a Franka Panda in a complex
# environment. The target area (0.2 x 0.2 m, TCP pointing down, 0.22 m above the table) is
# ringed by four pillars turned 45 deg about z, a cross bar between the front pillars and a
# low wall on the start side; a shelf (side panel + two boards) stands to its left and a
# beam turned 30 deg about z hangs high above the start side. Same start configuration as
# default.yaml (TCP at 0.4, -0.55, 0.4).
name: scenario3_panda_complex
frame_id: world
robot: panda
base_pose: {position: [0.0, 0.0, 0.0], orientation: [0.0, 0.0, 0.0, 1.0]}
safety_offset: 0.05
obstacles:
  - {name: table, center: [0.35, 0.0, -0.025], size: [1.3, 1.4, 0.05]}
  # four pillars around the target area, turned 45 deg about z
  - {name: pillar_fl, center: [0.80, 0.30, 0.20], size: [0.05, 0.05, 0.40], orientation: [0.0, 0.0, 0.3826834, 0.9238795]}
  - {name: pillar_fr, center: [0.80, -0.30, 0.20], size: [0.05, 0.05, 0.40], orientation: [0.0, 0.0, 0.3826834, 0.9238795]}
  - {name: pillar_bl, center: [0.30, 0.30, 0.15], size: [0.05, 0.05, 0.30], orientation: [0.0, 0.0, 0.3826834, 0.9238795]}
  - {name: pillar_br, center: [0.30, -0.30, 0.15], size: [0.05, 0.05, 0.30], orientation: [0.0, 0.0, 0.3826834, 0.9238795]}
  # a bar between the front pillars and a low bar across the back
  - {name: bar_front, center: [0.80, 0.0, 0.32], size: [0.03, 0.60, 0.03]}
  - {name: bar_right, center: [0.55, -0.30, 0.25], size: [0.50, 0.03, 0.20]}
  # shelf on the left: side panel and two boards
  - {name: shelf_side, center: [0.55, 0.62, 0.35], size: [0.50, 0.03, 0.70]}
  - {name: shelf_board_low, center: [0.55, 0.50, 0.20], size: [0.50, 0.25, 0.02]}
  - {name: shelf_board_high, center: [0.55, 0.50, 0.50], size: [0.50, 0.25, 0.02]}
  # tilted beam above the start side
  - {name: beam, center: [0.35, -0.45, 0.95], size: [0.60, 0.04, 0.04], orientation: [0.0, 0.0, 0.2588190, 0.9659258]}
target_region:
  center: [0.55, 0.0, 0.22]
  size: [0.2, 0.2, 0.0]
  orientation: [1.0, 0.0, 0.0, 0.0]
  # TCP down, any yaw within ±45° about the tool axis (as the default scene: a top-down
  # grasp of a part at any heading; a square part is symmetric under 90° turns).
  orientation_range: [0.0, 0.0, 0.7854]
start_configuration: [-0.349, 0.525, -0.821, -1.319, 0.378, 1.686, -0.358]
tolerances: {position: 0.02, orientation: 0.1}
