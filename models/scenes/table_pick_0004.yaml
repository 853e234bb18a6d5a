# MotionBenchMaker table_pick_panda problem 0004 (../shared/data/motionbenchmaker), imported with
#   urplanner scene import-moveit $M/table_pick_panda/scene0004.yaml \
#     --request $M/table_pick_panda/request0004.yaml --grasp-object Can1 --safety-offset 0.04 \
#     --name table_pick_0004 --out table_pick_0004.yaml
# The side grasp of Can1 is backed off 0.19 m along the tool axis to a pre-grasp. At the
# default a_o = 0.05 m no table_pick problem imports: its grasps hold the tool 0.104 m above
# the table top, inside the 0.115 m margin a_r + a_o; with a_o = 0.04 m it is outside.
name: table_pick_0004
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
safety_offset: 0.04
obstacles:
- name: Can1
  center:
  - 0.5377813244910354
  - 0.7808808183325234
  - 0.2384723973722908
  size:
  - 0.06
  - 0.06
  - 0.12
  orientation:
  - 0.0
  - 0.0
  - 0.3529245649681615
  - 0.9356517789445141
- name: Cube
  center:
  - 0.2052345959323911
  - 1.04333066020217
  - 0.2884723973722907
  size:
  - 0.25
  - 0.25
  - 0.25
  orientation:
  - 0.0
  - 0.0
  - -0.09516100661391516
  - 0.9954618942080237
- name: Object1
  center:
  - 0.9039878645451941
  - 1.108196975573392
  - 0.2884723973722907
  size:
  - 0.1
  - 0.1
  - 0.35
  orientation:
  - 0.0
  - 0.0
  - -0.08061912965073977
  - 0.9967449803908507
- name: Object2
  center:
  - 0.8391188928298912
  - 0.7785863362376406
  - 0.3384723973722908
  size:
  - 0.2
  - 0.02
  - 0.4
  orientation:
  - 0.0
  - 0.0
  - 0.269757638663782
  - 0.9629282509006268
- name: Object3
  center:
  - 0.3045869379143811
  - 0.84802533594356
  - 0.3384723973722908
  size:
  - 0.02
  - 0.2
  - 0.4
  orientation:
  - 0.0
  - 0.0
  - 0.711499011975914
  - 0.7026870967630601
- name: Object4
  center:
  - 0.6079612439897405
  - 0.5627851083972217
  - 0.3384723973722908
  size:
  - 0.2
  - 0.05
  - 0.35
  orientation:
  - 0.0
  - 0.0
  - 0.7253167643991989
  - 0.688415275310969
- name: Object5
  center:
  - 0.6166023996546282
  - 1.138490591769137
  - 0.3384723973722908
  size:
  - 0.2
  - 0.05
  - 0.35
  orientation:
  - 0.0
  - 0.0
  - -0.2546118999972542
  - 0.9670433187710819
- name: table_leg_left_back
  center:
  - 0.5254494302643293
  - 1.837626675061692
  - -0.2115276026277093
  size:
  - 0.05
  - 0.05
  - 0.7
  orientation:
  - 0.0
  - 0.0
  - 0.3529245649681615
  - 0.9356517789445141
- name: table_leg_left_front
  center:
  - -0.1503502223313318
  - 1.243240580379469
  - -0.2115276026277093
  size:
  - 0.05
  - 0.05
  - 0.7
  orientation:
  - 0.0
  - 0.0
  - 0.3529245649681615
  - 0.9356517789445141
- name: table_leg_right_back
  center:
  - 1.648178720219638
  - 0.5611162201587763
  - -0.2115276026277093
  size:
  - 0.05
  - 0.05
  - 0.7
  orientation:
  - 0.0
  - 0.0
  - 0.3529245649681615
  - 0.9356517789445141
- name: table_leg_right_front
  center:
  - 0.9723790676239771
  - -0.03326987452344618
  - -0.2115276026277093
  size:
  - 0.05
  - 0.05
  - 0.7
  orientation:
  - 0.0
  - 0.0
  - 0.3529245649681615
  - 0.9356517789445141
- name: table_top
  center:
  - 0.7489142489441533
  - 0.9021784002691229
  - 0.1384723973722907
  size:
  - 1.2
  - 2.0
  - 0.04
  orientation:
  - 0.0
  - 0.0
  - 0.3529245649681615
  - 0.9356517789445141
target_region:
  center:
  - 0.38284128259133243
  - 0.6441757214197315
  - 0.26352570100394107
  size:
  - 0.1
  - 0.1
  - 0.0
  orientation:
  - -0.25088237146353914
  - 0.6610617817114677
  - 0.2508618511900682
  - 0.6611533014867149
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
