# A cell of our own (issue 14): a Panda picking top-down inside an open cabinet, with a
# post on the far side of the table. Trained once with the default call distribution; not
# used to tune anything.
name: shelf_cell
frame_id: world
robot: panda
base_pose: {position: [0.0, 0.0, 0.0], orientation: [0.0, 0.0, 0.0, 1.0]}
safety_offset: 0.05
obstacles:
  - {name: table, center: [0.35, 0.0, -0.025], size: [1.3, 1.4, 0.05]}
  - {name: cabinet_back, center: [0.92, 0.0, 0.475], size: [0.04, 0.64, 0.95]}
  - {name: cabinet_left, center: [0.71, 0.32, 0.475], size: [0.42, 0.04, 0.95]}
  - {name: cabinet_right, center: [0.71, -0.32, 0.475], size: [0.42, 0.04, 0.95]}
  - {name: cabinet_top, center: [0.71, 0.0, 0.97], size: [0.42, 0.68, 0.04]}
  - {name: post, center: [0.20, 0.40, 0.30], size: [0.06, 0.06, 0.60]}
target_region:
  center: [0.70, 0.0, 0.20]
  size: [0.16, 0.3, 0.0]
  orientation: [1.0, 0.0, 0.0, 0.0]
start_configuration: [0.0, -0.6, 0.0, -2.3, 0.0, 1.7, 0.785]
tolerances: {position: 0.02, orientation: 0.1}
