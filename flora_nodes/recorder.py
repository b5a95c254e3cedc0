"""``recorder``: writes live topics to MCAP bags (rosbag2-compatible), one per episode or one per run.

Messages are stored as the CDR bytes rclpy receives (``raw=True`` subscriptions), nothing is
decoded on the way. Topics are subscribed as soon as they appear on the graph (their type is
looked up there). With ``split_by_episode`` a new bag starts at every EpisodeEvent START; bags are
flushed chunk by chunk, so a crash loses at most the last chunk.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from flora.bags import BagWriter
from flora.robot.topics import CameraTopics, DriverTopics, FloraTopics
from flora_msgs_py import convert
from flora_nodes.node_support import declare_dataclass_parameters, run_node


def default_topics() -> tuple[str, ...]:
    c, d, f = CameraTopics(), DriverTopics(), FloraTopics()
    return (c.color, c.depth, c.camera_info, d.joint_states, d.current_pose, d.equilibrium_pose, f.action,
            f.success, f.rois, f.flow, f.potential, f.reward, f.ground_truth)


@dataclass(frozen=True)
class RecorderConfig:
    """Parameters of the ``recorder`` node."""

    out_dir: str = "bags"
    topics: tuple[str, ...] = field(default_factory=default_topics)
    split_by_episode: bool = True
    discovery_period_s: float = 0.5
    flora: FloraTopics = field(default_factory=FloraTopics)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        from flora_msgs.msg import EpisodeEvent

        self.cfg = declare_dataclass_parameters(self, RecorderConfig)
        self.out_dir = Path(self.cfg.out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.types: dict[str, str] = {}
        self.bag: BagWriter | None = None
        self.bags_written: list[Path] = []
        self.create_subscription(EpisodeEvent, self.cfg.flora.episode_event, self.on_event, self.qos)
        self.create_timer(self.cfg.discovery_period_s, self.discover)
        if not self.cfg.split_by_episode:
            self.open(self.out_dir / time.strftime("record-%Y%m%d-%H%M%S.mcap"))
        self.get_logger().info(f"recording {len(self.cfg.topics)} topics into {self.out_dir}")

    def discover(self) -> None:
        wanted = set(self.cfg.topics) - set(self.types)
        for topic, types in self.get_topic_names_and_types():
            if topic in wanted and types:
                self.types[topic] = types[0]
                self.create_subscription(convert.ros_message_class(types[0]), topic,
                                         lambda data, t=topic: self.on_message(t, data), self.qos, raw=True)
                self.get_logger().info(f"recording {topic} ({types[0]})")

    def on_event(self, msg) -> None:
        if msg.event == convert.EPISODE_START and self.cfg.split_by_episode:
            name = f"episode_{msg.episode:05d}_{msg.task or 'task'}_{msg.variant or 'default'}_seed{msg.seed}.mcap"
            self.open(self.out_dir / name)
        if self.bag is not None:
            stamp = convert.stamp_ns_of(msg)
            self.bag.write_serialized(self.cfg.flora.episode_event, "flora_msgs/msg/EpisodeEvent",
                                      serialize_message(msg), stamp or time.time_ns())
        if msg.event == convert.EPISODE_END and self.cfg.split_by_episode:
            self.close_bag()

    def on_message(self, topic: str, data: bytes) -> None:
        if self.bag is not None:
            self.bag.write_serialized(topic, self.types[topic], data, time.time_ns())

    def open(self, path: Path) -> None:
        self.close_bag()
        self.bag = BagWriter(path)
        self.get_logger().info(f"writing {path}")

    def close_bag(self) -> None:
        if self.bag is not None:
            self.bag.close()
            self.bags_written.append(self.bag.path)
            self.get_logger().info(f"closed {self.bag.path} ({self.bag.message_count} messages)")
            self.bag = None

    def close(self) -> None:
        self.close_bag()


def main() -> int:
    return run_node(RecorderNode)


if __name__ == "__main__":
    raise SystemExit(main())
