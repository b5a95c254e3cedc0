"""Starting the FLORA-ROS node graph without ``ros2 launch`` (which PyPI does not ship)."""
