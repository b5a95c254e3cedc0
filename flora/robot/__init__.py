"""The robot side, ROS-free: the safety filter every command to an arm (real or simulated) passes."""
