"""FLORA core: the ROS-free library behind FLORA-ROS.

Everything under ``flora`` (flow extraction, potential programs, PBRS-MS shaping, reward learning,
RLPD, the MuJoCo tasks, bags and evaluation) is importable and testable without ROS: no module in
this package imports ``rclpy``. The ROS 2 nodes in ``flora_nodes`` are thin adapters around it, and
a test proves the boundary holds.
"""

__version__ = "0.1.0"
