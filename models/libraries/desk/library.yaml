format: urplanner-policy-library
version: 1
entries:
- name: desk_region1
  policy: desk_region1.pt
  scene: desk_region1.yaml
  robot: panda
  scene_hash: 370494697e2ee7913f49c5e2c4f6f719ae6499aa15068df37eacd9195a201ed5
  goal_margin: 0.05
  target_region:
    center:
    - 0.45
    - -0.4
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
  occupancy:
  - desk
  - region2_volume
  - region3_volume
  info:
    workcell: desk
- name: desk_region2
  policy: desk_region2.pt
  scene: desk_region2.yaml
  robot: panda
  scene_hash: 259119a7d301045ea5f281ae014d6f7f4229af4439a4a3af0b7bfff4cf998347
  goal_margin: 0.05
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
  occupancy:
  - desk
  - region1_volume
  - region3_volume
  info:
    workcell: desk
- name: desk_region3
  policy: desk_region3.pt
  scene: desk_region3.yaml
  robot: panda
  scene_hash: 2293c773368c260cdca30d83beb9dfabeaff4e25e24f87612ba12c64c0c5d750
  goal_margin: 0.05
  target_region:
    center:
    - 0.45
    - 0.4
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
  occupancy:
  - desk
  - region1_volume
  - region2_volume
  info:
    workcell: desk
