"""Planning: inverse kinematics, the joint-path type, the planner interface and the classical
IK + OMPL baseline."""
