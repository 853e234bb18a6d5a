# The desk of the paper's Fig. 8.3: a Panda behind a desk whose workspace is split into
# three regions along y (models/workcells/desk.yaml). This base scene holds only the desk
# top (it lives here, not in models/scenes: alone it is no planning problem); `urplanner
# library build models/workcells/desk.yaml` adds, for each region's sub-policy, the other
# two regions' obstacle volumes. Its own target region is region 2's.
name: desk
frame_id: world
robot: panda
base_pose: {position: [0.0, 0.0, 0.0], orientation: [0.0, 0.0, 0.0, 1.0]}
safety_offset: 0.05
obstacles:
  - {name: desk, center: [0.35, 0.0, -0.025], size: [1.3, 1.6, 0.05]}
target_region:
  center: [0.45, 0.0, 0.35]
  size: [0.2, 0.2, 0.0]
  orientation: [1.0, 0.0, 0.0, 0.0]
start_configuration: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
tolerances: {position: 0.02, orientation: 0.1}
