# Parameters of planner_server (node `urplanner`). Start it with
#   planner_server --ros-args --params-file <this file>
# Every value here is also the built-in default; edit a copy for another workcell.
urplanner:
  ros__parameters:
    scene: default                  # models/scenes/<name>.yaml or a scene YAML path
    robot: ""                       # robot spec replacing the scene's ("" = the scene's)
    robot_description: ""           # URDF text replacing the scene's robot
    policy: ""                      # policy file or folder ("" = models/policies)
    base_frame: ""                  # "" = the robot's base frame (panda_link0)
    default_velocity_scaling: 0.25  # as MoveIt's default set-up in the paper
    default_acceleration_scaling: 0.25
    timeout: 5.0                    # s, when a request says 0
    rollout_order: [actor, ape2]    # mu(s) first, then APE2's V_HPE selection
    retries: 3                      # seeded APE2 rollouts after the policy's own
    fallback: true                  # IK + OMPL RRTConnect when every rollout fails
    fallback_time_limit: 2.0        # s
    sample_period: 0.05             # s between trajectory points
    default_position_tolerance: 0.001     # m, when a request says 0 (MoveIt's 1 mm)
    default_orientation_tolerance: 0.01   # rad, when a request says 0
    min_position_tolerance: 0.0001        # m, tighter requests are INVALID_GOAL_CONSTRAINTS
    min_orientation_tolerance: 0.001      # rad
    shortcut: true                  # straighten learned paths before timing
    joint_name_map: [""]            # "external:internal" entries, e.g. "joint1:panda_joint1"
    static_transforms: [""]         # "FRAME x y z qx qy qz qw": FRAME's pose in the base frame
    threads: 4                      # executor threads
    library: ""                     # policy library folder ("" = none; see README)
    auto_train: true                # train a sub-policy when none applies (needs library)
    auto_train_episodes: 300        # episodes of each background training
    auto_train_dir: ""              # "" = <library>/auto_runs
