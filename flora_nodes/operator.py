"""One-shot operator signals for ``flora operator``: publish a std_msgs/Bool, call a std_srvs/Trigger, read status.

For robot PCs without the ``ros2`` command line (pip-only installs): the operator declares success,
says the scene is reset (ready), asserts / releases / clears the e-stop and sends the arm home.
"""

from __future__ import annotations

import time

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


class _Session:
    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("flora_operator", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def publish_bool(topic: str, value: bool, wait_s: float = 5.0) -> tuple[bool, str]:
    """Publish one Bool once someone listens (up to ``wait_s``) and wait for its ack; (delivered, message)."""
    from std_msgs.msg import Bool

    session = _Session()
    try:
        pub = session.node.create_publisher(Bool, topic, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        heard = session.spin_until(lambda: pub.get_subscription_count() >= 1, wait_s)
        pub.publish(Bool(data=value))
        if not heard:
            return False, (f"nobody subscribes {topic} (is the graph running, on this ROS_DOMAIN_ID?); "
                           "published anyway")
        # Leaving before the reader acknowledged loses the sample (a fixed 0.3 s wait did, under load in CI).
        if not pub.wait_for_all_acked(Duration(seconds=wait_s)):
            return False, f"published {str(value).lower()} on {topic}, but no subscriber acknowledged it in {wait_s} s"
        return True, f"published {str(value).lower()} on {topic}"
    finally:
        session.close()


def call_trigger(service: str, timeout_s: float) -> tuple[bool, str]:
    """Call a std_srvs/Trigger service: (its success, its message)."""
    from std_srvs.srv import Trigger

    session = _Session()
    try:
        client = session.node.create_client(Trigger, service)
        if not session.spin_until(client.service_is_ready, min(timeout_s, 10.0)):
            return False, f"no service {service} (is the bridge running, on this ROS_DOMAIN_ID?)"
        future = client.call_async(Trigger.Request())
        if not session.spin_until(future.done, timeout_s):
            return False, f"{service} did not answer within {timeout_s} s"
        reply = future.result()
        return bool(reply.success), reply.message
    finally:
        session.close()


def read_status(topic: str, timeout_s: float = 5.0) -> str | None:
    """The bridge's latest status (it is latched), or None when none arrives."""
    from std_msgs.msg import String

    session = _Session()
    got: list[str] = []
    try:
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        session.node.create_subscription(String, topic, lambda m: got.append(m.data), qos)
        session.spin_until(lambda: bool(got), timeout_s)
        return got[-1] if got else None
    finally:
        session.close()
