"""ament_python package for robot PCs with a system ROS 2 Jazzy: ``colcon build`` in ``ros_ws/``.

The Python packages are the repository's own (symlinked here), so a colcon build and a pip
install run the same code. Third-party Python dependencies (torch, mujoco, opencv, ...) come
from pip, see the README's "On the robot" section.
"""

from setuptools import find_packages, setup

PACKAGE = "flora_ros"
# One executable per node, so `ros2 run flora_ros <node>` works; the list grows with flora_nodes/.
NODE_EXECUTABLES: list[str] = [
    "sim_franka", "franka_bridge", "camera", "tracker", "potential", "reward", "recorder", "learner", "success",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["flora*", "flora_nodes*", "flora_msgs_py*", "launch_scripts*"]),
    package_data={"": ["*.yaml", "*.xml", "*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    entry_points={
        "console_scripts": ["flora = flora.cli:main"]
        + [f"{node} = flora_nodes.{node}:main" for node in NODE_EXECUTABLES],
    },
)
