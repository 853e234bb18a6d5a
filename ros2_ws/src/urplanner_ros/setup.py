from setuptools import find_packages, setup

package_name = "urplanner_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "tests", "tests.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/launch", ["launch/demo.launch.py"]),
        (f"share/{package_name}/config", ["config/planner_server.yaml", "config/demo.rviz"]),
    ],
    install_requires=["setuptools"],
    python_requires=">=3.11",
    zip_safe=True,
    maintainer="URPlanner maintainers",
    maintainer_email="urplanner@example.com",
    description="ROS 2 nodes of URPlanner.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "urplanner_ping = urplanner_ros.ping:main",
            "replanner = urplanner_ros.replanner:main",
            "trainer = urplanner_ros.trainer_node:main",
            "fake_arm = urplanner_ros.fake_arm:main",
            "basket = urplanner_ros.basket:main",
            "task_executive = urplanner_ros.task_executive:main",
            "pick_place = urplanner_ros.pick_place:main",
            "recorder = urplanner_ros.recorder:main",
            "urplanner_demo = urplanner_ros.demo:main",
            "planner_server = urplanner_ros.planner_server:main",
            "description_publisher = urplanner_ros.description_publisher:main",
            "urplanner_move = urplanner_ros.move_client:main",
        ],
    },
)
