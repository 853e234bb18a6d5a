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
            "urplanner_ping = urplanner_ros.start:urplanner_ping",
            "replanner = urplanner_ros.start:replanner",
            "trainer = urplanner_ros.start:trainer",
            "fake_arm = urplanner_ros.start:fake_arm",
            "basket = urplanner_ros.start:basket",
            "task_executive = urplanner_ros.start:task_executive",
            "pick_place = urplanner_ros.start:pick_place",
            "recorder = urplanner_ros.start:recorder",
            "urplanner_demo = urplanner_ros.start:urplanner_demo",
            "planner_server = urplanner_ros.start:planner_server",
            "description_publisher = urplanner_ros.start:description_publisher",
            "urplanner_move = urplanner_ros.start:urplanner_move",
        ],
    },
)
