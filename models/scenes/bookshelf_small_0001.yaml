# MotionBenchMaker bookshelf_small_panda problem 0001 (../shared/data/motionbenchmaker), imported with
#   urplanner scene import-moveit $M/bookshelf_small_panda/scene0001.yaml \
#     --request $M/bookshelf_small_panda/request0001.yaml --grasp-object Can3 \
#     --name bookshelf_small_0001 --out bookshelf_small_0001.yaml
# The grasp goal (in contact with Can3) is backed off 0.27 m along the tool axis to a
# pre-grasp (auto: the smallest 5 mm step the service accepts over the whole region).
name: bookshelf_small_0001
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
- name: Can1
  center:
  - 0.2477726773362563
  - -1.073506349336661
  - 0.2979866994332424
  size:
  - 0.06
  - 0.06
  - 0.14
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
- name: Can2
  center:
  - 0.7393954056403611
  - -0.6000555361353568
  - 0.2979866994332424
  size:
  - 0.06
  - 0.06
  - 0.14
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
- name: Can3
  center:
  - 0.1560952268922272
  - -0.6715198999901434
  - 0.2979866994332424
  size:
  - 0.06
  - 0.06
  - 0.14
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
- name: shelf_bottom
  center:
  - 0.5896088862799895
  - -1.012333107355894
  - 0.2179866994332423
  size:
  - 1.2
  - 1.0
  - 0.04
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
- name: shelf_top
  center:
  - 0.5896088862799895
  - -1.012333107355894
  - 0.5179866994332424
  size:
  - 1.2
  - 1.0
  - 0.04
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
- name: side_left
  center:
  - 0.1436391099993291
  - -1.238410436259474
  - 0.3679866994332422
  size:
  - 1.2
  - 0.04
  - 0.34
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
- name: side_right
  center:
  - 1.03557866256065
  - -0.7862557784523139
  - 0.3679866994332422
  size:
  - 1.2
  - 0.04
  - 0.34
  orientation:
  - 0.0
  - 0.0
  - -0.5233762232815127
  - 0.8521017127688338
target_region:
  center:
  - 0.027531842541744414
  - -0.4165855928319522
  - 0.3491558306369274
  size:
  - 0.1
  - 0.1
  - 0.0
  orientation:
  - 0.36756970088993257
  - 0.6016191101365134
  - -0.3699966677949028
  - 0.6050201873713832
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
  orientation: 0.2
max_steps: 200
max_joint_step: 0.05
