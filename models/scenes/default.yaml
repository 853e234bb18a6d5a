# Default workcell (paper Fig. 7.1): a Panda on a table next to a bin (three walls) behind a
# divider wall; the start pose is on the far side of the divider, so every straight joint
# line to the bin collides and the planner has to go over the divider.
name: default
frame_id: world
robot: panda
base_pose: {position: [0.0, 0.0, 0.0], orientation: [0.0, 0.0, 0.0, 1.0]}
safety_offset: 0.05
obstacles:
  - {name: table, center: [0.35, 0.0, -0.025], size: [1.3, 1.4, 0.05]}
  - {name: bin_front, center: [0.80, 0.0, 0.10], size: [0.04, 0.7, 0.20]}
  - {name: bin_back, center: [0.30, 0.0, 0.10], size: [0.04, 0.7, 0.20]}
  - {name: bin_left, center: [0.55, 0.36, 0.10], size: [0.54, 0.04, 0.20]}
  - {name: divider, center: [0.55, -0.36, 0.175], size: [0.54, 0.04, 0.35]}
target_region:
  center: [0.55, 0.0, 0.22]
  size: [0.2, 0.2, 0.0]
  orientation: [1.0, 0.0, 0.0, 0.0]
  # TCP down, any yaw within ±45° about the tool axis: a top-down grasp of an object
  # lying at any heading up to 45° off the nominal one (a square part is symmetric under
  # 90° turns, so ±45° covers every heading of it).
  orientation_range: [0.0, 0.0, 0.7854]
start_configuration: [-0.349, 0.525, -0.821, -1.319, 0.378, 1.686, -0.358]
tolerances: {position: 0.02, orientation: 0.1}
