"""Test peer: publishes one known FlowState repeatedly on /flora/flow until a subscriber has it or time runs out."""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy

from flora.flow import MotionFlow
from flora_msgs_py.convert import flow_state_fields, ros_message_class, to_ros

TIMEOUT_S = 20.0


def known_flow() -> MotionFlow:
    rng = np.random.default_rng(7)
    return MotionFlow.from_groups(
        {"gripper": rng.normal(size=(4, 3)), "object": rng.normal(size=(3, 3))},
        visible={"gripper": [1, 1, 0, 1], "object": [1, 0, 1]},
    )


def main() -> int:
    rclpy.init()
    node = rclpy.create_node("flow_publisher_peer")
    publisher = node.create_publisher(ros_message_class("flora_msgs/msg/FlowState"), "/flora/flow", 10)
    msg = to_ros("flora_msgs/msg/FlowState", flow_state_fields(known_flow(), 1_234_567_890, 3, 42, "camera"))
    deadline = time.monotonic() + TIMEOUT_S
    # Discovery can take seconds (NOTES.md): publish only once the listener is matched.
    while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if publisher.get_subscription_count() < 1:
        print("no subscriber matched", file=sys.stderr)
        return 1
    while publisher.get_subscription_count() >= 1 and time.monotonic() < deadline:
        publisher.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
