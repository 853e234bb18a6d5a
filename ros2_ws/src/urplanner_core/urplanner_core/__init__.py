"""URPlanner core: robot, scene, geometry and planning in pure Python (no ROS imports)."""

__version__ = "0.1.0"
