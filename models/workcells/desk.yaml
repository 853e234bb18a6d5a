# The paper's Fig. 8.3 desk: three regions along y. Sub-policy desk_regionN trains with
# regionN's target and the other two regions' volumes (0.3 x 0.3 x 0.2 m blocks standing
# on the desk) as obstacles. Format: urplanner_core/library/build.py.
name: desk
scene: desk_scene.yaml
train: sub-policy             # the sub-policy recipe (urplanner_core/training/recipe.py)
regions:
  - name: region1
    volume: {center: [0.45, -0.4, 0.1], size: [0.3, 0.3, 0.2]}
    target: {center: [0.45, -0.4, 0.35], size: [0.2, 0.2, 0.0], orientation: [1.0, 0.0, 0.0, 0.0]}
  - name: region2
    volume: {center: [0.45, 0.0, 0.1], size: [0.3, 0.3, 0.2]}
    target: {center: [0.45, 0.0, 0.35], size: [0.2, 0.2, 0.0], orientation: [1.0, 0.0, 0.0, 0.0]}
  - name: region3
    volume: {center: [0.45, 0.4, 0.1], size: [0.3, 0.3, 0.2]}
    target: {center: [0.45, 0.4, 0.35], size: [0.2, 0.2, 0.0], orientation: [1.0, 0.0, 0.0, 0.0]}
