"""The Python side of the ``flora_msgs`` interfaces.

``convert`` turns messages into numpy/core objects and back, ``schemas`` gives the MCAP schema
text of any ROS message type so bags can be written without rclpy, and ``build`` compiles the
``flora_msgs`` interface package against the pip-installed ROS 2 wheels when no system ROS
provides it. Nothing here imports rclpy at import time.
"""

FLORA_MSG_TYPES = (
    "flora_msgs/msg/RoiArray",
    "flora_msgs/msg/FlowState",
    "flora_msgs/msg/PotentialState",
    "flora_msgs/msg/RewardState",
    "flora_msgs/msg/EpisodeEvent",
    "flora_msgs/msg/Action",
    "flora_msgs/msg/SimGroundTruth",
    "flora_msgs/msg/SuccessSignal",
    "flora_msgs/msg/RgbdFrame",
)
