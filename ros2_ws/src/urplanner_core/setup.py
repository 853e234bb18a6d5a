from setuptools import find_packages, setup

package_name = "urplanner_core"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "tests", "tests.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
    ],
    install_requires=["numpy", "numba"],
    # Library builds on a Ray cluster (urplanner library build --ray ADDRESS).
    extras_require={"ray": ["ray>=2.9"]},
    python_requires=">=3.11",
    zip_safe=True,
    maintainer="URPlanner maintainers",
    maintainer_email="urplanner@example.com",
    description="URPlanner core library (pure Python, no ROS).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "urplanner = urplanner_core.cli:main",
        ],
    },
)
