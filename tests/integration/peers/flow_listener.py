"""Test peer: waits for one FlowState on /flora/flow and prints it as JSON (stamp, counters, flow arrays)."""

from __future__ import annotations

import json
import sys
import time

import rclpy

from flora_msgs_py.convert import motion_flow_from_msg, ros_message_class, stamp_ns_of

TIMEOUT_S = 20.0


def main() -> int:
    rclpy.init()
    node = rclpy.create_node("flow_listener_peer")
    received = []
    node.create_subscription(ros_message_class("flora_msgs/msg/FlowState"), "/flora/flow", received.append, 10)
    deadline = time.monotonic() + TIMEOUT_S
    while not received and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()
    if not received:
        print("no FlowState received", file=sys.stderr)
        return 1
    msg = received[0]
    flow = motion_flow_from_msg(msg)
    print(
        json.dumps(
            {
                "stamp_ns": stamp_ns_of(msg),
                "frame_id": msg.header.frame_id,
                "episode": msg.episode,
                "step": msg.step,
                "names": list(flow.names),
                "counts": flow.counts.tolist(),
                "points": flow.points.tolist(),
                "visible": flow.visible.tolist(),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
