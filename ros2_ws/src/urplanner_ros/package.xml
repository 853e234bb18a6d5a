<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>urplanner_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 nodes of URPlanner: thin glue between ROS messages and urplanner_core.</description>
  <maintainer email="urplanner@example.com">URPlanner maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Everything the nodes, the demo and the launch file import (tests/ros/test_deployment.py
       checks the list against the imports). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>urplanner_core</exec_depend>
  <exec_depend>urplanner_msgs_py</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>shape_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- Goals in any frame where it is installed (optional at runtime). -->
  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- Started by the demo launch file: the robot on /robot_description + TF, optional RViz. -->
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
