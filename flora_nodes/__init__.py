"""Thin rclpy nodes, one file per node. Each converts messages to core objects (``flora_msgs_py``)
and calls the core (``flora``); no algorithm lives here."""
