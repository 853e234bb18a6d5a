"""The URPlanner demo on a full ROS 2 Jazzy install: ``ros2 launch urplanner_ros demo.launch.py``.

Starts planner_server (``config/planner_server.yaml``), fake_arm and the recorder; runs
the task executive over ``goals`` goals; when it exits, starts the basket and the
replanner. Stop with Ctrl-C, then analyse with ``urplanner bag analyze <bag>``. (Without
``ros2 launch``, ``urplanner_demo`` runs the same phases and the analysis in one command.)
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

TOPICS = [
    "/joint_states",
    "/joint_trajectory_controller/joint_trajectory",
    "/urplanner/planned_trajectory",
    "/urplanner/markers",
    "/urplanner/goal",
    "/task_executive/goal",
    "/replanner/planned_trajectory",
    "/replanner/status",
]


def generate_launch_description() -> LaunchDescription:
    scene = LaunchConfiguration("scene")
    goals = LaunchConfiguration("goals")
    bag = LaunchConfiguration("bag")
    executive = Node(
        package="urplanner_ros",
        executable="task_executive",
        output="screen",
        parameters=[{"scene": scene, "goal_count": goals}],
    )
    tracking = [
        Node(package="urplanner_ros", executable="basket", parameters=[{"scene": scene}]),
        Node(
            package="urplanner_ros",
            executable="replanner",
            output="screen",
            parameters=[{"scene": scene}],
        ),
    ]
    return LaunchDescription(
        [
            DeclareLaunchArgument("scene", default_value="default"),
            DeclareLaunchArgument("goals", default_value="10"),
            DeclareLaunchArgument("bag", default_value="out/bags/urplanner_demo"),
            Node(
                package="urplanner_ros",
                executable="recorder",
                parameters=[{"topics": TOPICS, "output": bag}],
            ),
            Node(
                package="urplanner_ros",
                executable="planner_server",
                output="screen",
                parameters=[
                    PathJoinSubstitution(
                        [FindPackageShare("urplanner_ros"), "config", "planner_server.yaml"]
                    ),
                    {"scene": scene},
                ],
            ),
            Node(package="urplanner_ros", executable="fake_arm", parameters=[{"scene": scene}]),
            executive,
            RegisterEventHandler(OnProcessExit(target_action=executive, on_exit=tracking)),
        ]
    )
