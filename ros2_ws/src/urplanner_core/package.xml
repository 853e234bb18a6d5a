<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>urplanner_core</name>
  <version>0.1.0</version>
  <description>URPlanner core library: robot and scene models, geometry and learned planning in pure Python, with no ROS dependency.</description>
  <maintainer email="urplanner@example.com">URPlanner maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- torch, pin (Pinocchio), yourdfpy, ompl, toppra and ruckig have no rosdep keys
       in Jazzy; they come from requirements.txt. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
