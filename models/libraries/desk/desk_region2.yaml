name: desk_region2
frame_id: world
robot: panda
base_pose:
  position:
  - 0.0
  - 0.0
  - 0.0
  orientation:
  - 0.0
  - 0.0
  - 0.0
  - 1.0
safety_offset: 0.05
obstacles:
- name: desk
  center:
  - 0.35
  - 0.0
  - -0.025
  size:
  - 1.3
  - 1.6
  - 0.05
  orientation:
  - 0.0
  - 0.0
  - 0.0
  - 1.0
- name: region1_volume
  center:
  - 0.45
  - -0.4
  - 0.1
  size:
  - 0.3
  - 0.3
  - 0.2
  orientation:
  - 0.0
  - 0.0
  - 0.0
  - 1.0
- name: region3_volume
  center:
  - 0.45
  - 0.4
  - 0.1
  size:
  - 0.3
  - 0.3
  - 0.2
  orientation:
  - 0.0
  - 0.0
  - 0.0
  - 1.0
target_region:
  center:
  - 0.45
  - 0.0
  - 0.35
  size:
  - 0.2
  - 0.2
  - 0.0
  orientation:
  - 1.0
  - 0.0
  - 0.0
  - 0.0
  orientation_range:
  - 0.0
  - 0.0
  - 0.0
start_configuration:
- 0.0
- -0.785
- 0.0
- -2.356
- 0.0
- 1.571
- 0.785
tolerances:
  position: 0.02
  orientation: 0.1
max_steps: 200
max_joint_step: 0.05
