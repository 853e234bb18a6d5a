"""URPlanner ROS 2 glue: nodes that convert messages to urplanner_core calls and back."""
