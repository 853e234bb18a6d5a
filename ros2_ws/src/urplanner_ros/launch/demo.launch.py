"""The URPlanner demo on a full ROS 2 Jazzy install: ``ros2 launch urplanner_ros demo.launch.py``.

Starts the recorder (a new bag per launch: ``bag:=`` empty picks
``out/bags/urplanner_demo_<date-time>``), robot_state_publisher (the scene robot's URDF on
the latched ``/robot_description``, and TF), planner_server (``config/planner_server.yaml``),
fake_arm and, with ``rviz:=true``, RViz with ``config/demo.rviz``; runs the task executive
over ``goals`` goals (the MoveToPose action); when it exits, starts the basket and the
replanner. Stop with Ctrl-C, then analyse with ``urplanner bag analyze <bag>``. (Without
``ros2 launch``, ``urplanner_demo`` runs the same phases and the analysis in one command.)
"""

from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from urplanner_core.scene.scene import load_scene
from urplanner_ros.demo import TOPICS, run_bag_path

PACKAGE = "urplanner_ros"


def _nodes(context: LaunchContext) -> list:
    scene = LaunchConfiguration("scene").perform(context)
    bag = LaunchConfiguration("bag").perform(context) or run_bag_path()
    urdf = load_scene(scene).robot.urdf_xml
    executive = Node(
        package=PACKAGE,
        executable="task_executive",
        output="screen",
        parameters=[{"scene": scene, "goal_count": LaunchConfiguration("goals")}],
    )
    tracking = [
        Node(package=PACKAGE, executable="basket", parameters=[{"scene": scene}]),
        Node(
            package=PACKAGE, executable="replanner", output="screen", parameters=[{"scene": scene}]
        ),
    ]
    return [
        Node(
            package=PACKAGE,
            executable="recorder",
            parameters=[{"topics": list(TOPICS), "output": bag}],
        ),
        Node(
            package="robot_state_publisher",
            executable="robot_state_publisher",
            parameters=[{"robot_description": urdf}],
        ),
        Node(
            package=PACKAGE,
            executable="planner_server",
            output="screen",
            parameters=[
                PathJoinSubstitution([FindPackageShare(PACKAGE), "config", "planner_server.yaml"]),
                {"scene": scene},
            ],
        ),
        Node(package=PACKAGE, executable="fake_arm", parameters=[{"scene": scene}]),
        Node(
            package="rviz2",
            executable="rviz2",
            arguments=[
                "-d",
                PathJoinSubstitution([FindPackageShare(PACKAGE), "config", "demo.rviz"]),
            ],
            condition=IfCondition(LaunchConfiguration("rviz")),
        ),
        executive,
        RegisterEventHandler(OnProcessExit(target_action=executive, on_exit=tracking)),
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [
            DeclareLaunchArgument("scene", default_value="default"),
            DeclareLaunchArgument("goals", default_value="10"),
            DeclareLaunchArgument(
                "bag", default_value="", description="bag directory ('' = a new one per run)"
            ),
            DeclareLaunchArgument("rviz", default_value="false"),
            OpaqueFunction(function=_nodes),
        ]
    )
