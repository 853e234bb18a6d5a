# A pick-and-place cycle in the shipped bookshelf scene (urplanner_core.execution.pick_cycle):
# pick Can3 from the lower shelf and put it down beside where it stood.
scene: bookshelf_small_0001
object: Can3
# MotionBenchMaker bookshelf_small_panda request0001's joint-space goal: the grasp of Can3
# (../shared/data/motionbenchmaker), whose TCP pose the importer backed off 0.27 m along the
# tool axis to the scene's pre-grasp region.
grasp_configuration: [1.48904932702624, -0.1466710603206631, -2.884974659739898,
                      -2.17455683759071, 2.709922823933047, 2.353209641613885,
                      1.06196398075046]
approach: 0.27
lift: 0.02
