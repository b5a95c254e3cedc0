"""The live half of ``flora doctor``: which topics the ROS graph offers, how often they arrive, what they hold.

Subscribes best-effort (which matches reliable and best-effort publishers alike), so a QoS choice of
the driver never hides a topic. Only small fields of the last message are kept (sizes, encoding, K).
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.doctor import TopicSample
from flora_msgs_py import convert

_KEEP = ("width", "height", "encoding", "k")


def probe(topics: Mapping[str, str], window_s: float, discovery_s: float | None = None) -> dict[str, TopicSample]:
    """Topic → what was seen, for ``topics`` (name → expected ROS type) over ``window_s`` seconds.

    Waits up to ``discovery_s`` (default: ``window_s``) for every topic to be advertised first.
    """
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("flora_doctor", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    samples = {topic: TopicSample(topic, type_name) for topic, type_name in topics.items()}
    try:
        deadline = time.monotonic() + (window_s if discovery_s is None else discovery_s)
        while True:
            offered = dict(node.get_topic_names_and_types())
            if all(t in offered for t in topics) or time.monotonic() > deadline:
                break
            executor.spin_once(timeout_sec=0.05)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic, sample in samples.items():
            sample.advertised_types = tuple(offered.get(topic, ()))
            if sample.type_name in sample.advertised_types:
                node.create_subscription(convert.ros_message_class(sample.type_name), topic,
                                         lambda msg, s=sample: _seen(s, msg), qos)
        start = time.monotonic()
        while time.monotonic() - start < window_s:
            executor.spin_once(timeout_sec=0.05)
        for sample in samples.values():
            sample.window_s = window_s
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    return samples


def _seen(sample: TopicSample, msg) -> None:
    sample.stamps_s.append(time.monotonic())
    sample.last = {k: (list(getattr(msg, k)) if k == "k" else getattr(msg, k)) for k in _KEEP if hasattr(msg, k)}
