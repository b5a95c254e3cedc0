"""Test peer: a node that spins until stopped, or exits with parameter `exit_code` after `exit_after_s` seconds."""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException


def main() -> int:
    rclpy.init()
    node = rclpy.create_node("spinning_node")
    exit_after = node.declare_parameter("exit_after_s", -1.0).value
    exit_code = node.declare_parameter("exit_code", 0).value
    print(f"node {node.get_name()} up", flush=True)
    deadline = time.monotonic() + exit_after if exit_after >= 0 else None
    try:
        while deadline is None or time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("stopping cleanly", flush=True)
        return 0
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    print("exiting on purpose", flush=True)
    return int(exit_code)


if __name__ == "__main__":
    sys.exit(main())
