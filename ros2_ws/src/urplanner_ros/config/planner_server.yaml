# Parameters of planner_server (node `urplanner`). Start it with
#   planner_server --ros-args --params-file <this file>
# Every value here is also the built-in default; edit a copy for another workcell.
urplanner:
  ros__parameters:
    scene: default                  # models/scenes/<name>.yaml or a scene YAML path
    robot: ""                       # robot spec replacing the scene's ("" = the scene's)
    robot_description: ""           # URDF text replacing the scene's robot
    robot_description_timeout: 1.0  # s to wait for the latched robot_description topic (wins)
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
    stages: [servo, demos, proxy, nominal, via, home, retreat, escape, unwind]  # optional stages
    stage_order: true               # later stages in the policy's evidence order (stages.json)
    joint_name_map: [""]            # "external:internal" entries, e.g. "joint1:panda_joint1"
    static_transforms: [""]         # "FRAME x y z qx qy qz qw": FRAME's pose in the base frame
    tf_timeout: 0.2                 # s per tf2 lookup of another goal frame (full installs)
    threads: 4                      # executor threads
    diagnostics_period: 1.0         # s between /diagnostics messages
    # MoveToPose action: execution on the controller, monitored like joint_trajectory_controller
    command_topic: joint_trajectory_controller/joint_trajectory   # relative: in the namespace
    path_tolerance: 0.1             # rad, largest joint deviation while moving (0 = unchecked)
    goal_tolerance: 0.01            # rad, at the last point
    stopped_velocity_tolerance: 0.05  # rad/s
    goal_time_tolerance: 2.0        # s after the trajectory's end to meet goal_tolerance
    start_delay: 0.1                # s, trajectories are stamped this far ahead
    stop_deceleration_scaling: 1.0  # of the acceleration limits, on cancel / preemption
    state_timeout: 0.5              # s, older joint states abort a goal
    feedback_rate: 20.0             # Hz
    library: ""                     # policy library folder ("" = none; see README)
    auto_train: true                # train a sub-policy when none applies (needs library)
    auto_train_episodes: 300        # episodes of each background training
    auto_train_dir: ""              # "" = <library>/auto_runs
    auto_train_settle: 10.0         # s the scene must stay unchanged before a training starts
    auto_train_max_entries: 4       # auto entries kept (the oldest is evicted for a new one)
    auto_train_validation_goals: 5  # gate: joins only if it beats what answered (0 = no gate)
