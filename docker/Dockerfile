# URPlanner on a full ROS 2 Jazzy install (Ubuntu 24.04, Python 3.12).
#
# Unlike the pip-wheel set-up of the Makefile, ROS comes from /opt/ros/jazzy here, so the
# ros-jazzy-* wheels of requirements.txt are not installed. The Python dependencies
# (torch, pinocchio, rosbags, ...) live in /opt/venv, which also sees the apt ROS packages
# (--system-site-packages). colcon runs from that venv, so the console scripts colcon
# installs start with `#!/opt/venv/bin/python` (apt's colcon would write /usr/bin/python3,
# which cannot import the venv's packages); the build checks that. `.dockerignore` keeps
# the host's .venv and build outputs out of the context.
#
#   docker build -f docker/Dockerfile -t urplanner .
#   docker run --rm urplanner                 # runs the demo
#   docker run --rm -it urplanner bash        # workspace already sourced
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    ROS_DOMAIN_ID=42

# ROS packages the nodes import (urplanner_ros/package.xml), the launch tools and RViz.
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip \
        ros-jazzy-rclpy ros-jazzy-common-interfaces ros-jazzy-rosidl-default-generators \
        ros-jazzy-action-msgs ros-jazzy-diagnostic-msgs ros-jazzy-tf2-ros-py \
        ros-jazzy-launch ros-jazzy-launch-ros ros-jazzy-ros2launch \
        ros-jazzy-robot-state-publisher ros-jazzy-rviz2 \
        ros-jazzy-rmw-fastrtps-cpp \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /urplanner
COPY . /urplanner

# requirements.txt pins cp311 ROS wheels, so only the non-ROS lines are installed here, plus
# colcon (its pinned line) into the venv; constraints.txt (made on Python 3.11) is not used
# on this Python 3.12 image.
RUN python3 -m venv --system-site-packages /opt/venv \
    && grep -v -E '^(-c |ros-jazzy-|colcon-|catkin-pkg|torch==)' requirements.txt \
        > /tmp/requirements-noros.txt \
    && grep -E '^(colcon-common-extensions|catkin-pkg)==' requirements.txt \
        > /tmp/requirements-colcon.txt \
    && /opt/venv/bin/pip install --no-cache-dir \
        --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && /opt/venv/bin/pip install --no-cache-dir -r /tmp/requirements-noros.txt \
    && /opt/venv/bin/pip install --no-cache-dir -r /tmp/requirements-colcon.txt \
    && /opt/venv/bin/pip install --no-cache-dir --no-deps -e ros2_ws/src/urplanner_core

ENV PATH=/opt/venv/bin:$PATH

RUN . /opt/ros/jazzy/setup.sh \
    && cd ros2_ws \
    && /opt/venv/bin/colcon build --symlink-install \
        --cmake-args -DPython3_EXECUTABLE=/opt/venv/bin/python -DBUILD_TESTING=OFF \
    && head -n 1 install/urplanner_ros/lib/urplanner_ros/planner_server \
        | grep -qx '#!/opt/venv/bin/python' \
    && echo 'source /opt/ros/jazzy/setup.bash' >> /root/.bashrc \
    && echo 'source /urplanner/ros2_ws/install/setup.bash' >> /root/.bashrc

# Equivalent of `make demo`: the ROS demo (urplanner_demo starts the executables itself;
# `ros2 launch urplanner_ros demo.launch.py` is the launch-file variant). `urplanner demo`
# is the ROS-free core demo.
CMD ["bash", "-c", "source /opt/ros/jazzy/setup.bash && source ros2_ws/install/setup.bash && ros2 run urplanner_ros urplanner_demo"]
