"""``recorder``: writes live topics to MCAP bags (rosbag2-compatible), one per episode or one per run.

Messages are stored as the CDR bytes rclpy receives (``raw=True`` subscriptions), nothing is
re-encoded. Topics are subscribed as soon as they appear on the graph (their type is looked up
there). With ``split_by_episode`` each EpisodeEvent START opens a bag and its END closes it, and a
message goes to the episode its header stamp falls in (the frame rule of ``EpisodeEvent``), not
to whichever bag happened to be open when it arrived: messages wait ``hold_s`` so that an event
arriving a little after the frames it concerns still sorts them right. Bags are flushed chunk by
chunk, so a crash loses at most the last chunk.
"""

from __future__ import annotations

import struct
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from flora.bags import BagWriter
from flora.robot.topics import CameraTopics, DriverTopics, FloraTopics
from flora_msgs_py import convert
from flora_msgs_py.schemas import message_definition
from flora_nodes.node_support import declare_dataclass_parameters, run_node

NS_PER_S = 1_000_000_000


def default_topics() -> tuple[str, ...]:
    c, d, f = CameraTopics(), DriverTopics(), FloraTopics()
    return (c.color, c.depth, c.camera_info, d.joint_states, d.current_pose, d.equilibrium_pose, f.action,
            f.success, f.rois, f.flow, f.potential, f.reward, f.ground_truth)


def starts_with_header(type_name: str) -> bool:
    """True when the type's first field is a std_msgs/Header (its stamp then leads the CDR payload)."""
    for line in message_definition(type_name).splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return line.split()[0] in ("std_msgs/Header", "Header")
    return False


def cdr_header_stamp(data: bytes) -> int:
    """The header stamp of a CDR message whose first field is a Header (after the 4-byte encapsulation)."""
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * NS_PER_S + nanosec


@dataclass(frozen=True)
class RecorderConfig:
    """Parameters of the ``recorder`` node."""

    out_dir: str = "bags"
    topics: tuple[str, ...] = field(default_factory=default_topics)
    split_by_episode: bool = True
    hold_s: float = 0.5  # how long messages wait for a late episode event before they are written
    discovery_period_s: float = 0.5
    flora: FloraTopics = field(default_factory=FloraTopics)


@dataclass
class _Episode:
    start_ns: int
    writer: BagWriter
    end_ns: int | None = None


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        from flora_msgs.msg import EpisodeEvent

        self.cfg = declare_dataclass_parameters(self, RecorderConfig)
        self.out_dir = Path(self.cfg.out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.types: dict[str, tuple[str, bool]] = {}  # topic → (type, has a leading header)
        self.queue: deque[tuple[float, int, str, bytes]] = deque()  # (arrival, stamp, topic, data)
        self.episodes: list[_Episode] = []
        self.unassigned = 0
        self.run_bag: BagWriter | None = None
        self.create_subscription(EpisodeEvent, self.cfg.flora.episode_event, self.on_event, self.qos)
        self.create_timer(self.cfg.discovery_period_s, self.discover)
        self.create_timer(max(0.02, self.cfg.hold_s / 5), self.flush)
        if not self.cfg.split_by_episode:
            self.run_bag = BagWriter(self.out_dir / time.strftime("record-%Y%m%d-%H%M%S.mcap"))
        self.get_logger().info(f"recording {len(self.cfg.topics)} topics into {self.out_dir}")

    def discover(self) -> None:
        wanted = set(self.cfg.topics) - set(self.types)
        for topic, types in self.get_topic_names_and_types():
            if topic in wanted and types:
                self.types[topic] = (types[0], starts_with_header(types[0]))
                self.create_subscription(convert.ros_message_class(types[0]), topic,
                                         lambda data, t=topic: self.on_message(t, data), self.qos, raw=True)
                self.get_logger().info(f"recording {topic} ({types[0]})")

    def on_message(self, topic: str, data: bytes) -> None:
        has_header = self.types[topic][1]
        stamp = cdr_header_stamp(data) if has_header and len(data) >= 12 else time.time_ns()
        self.queue.append((time.monotonic(), stamp, topic, data))

    def on_event(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        data = serialize_message(msg)
        if self.cfg.split_by_episode and msg.event == convert.EPISODE_START:
            name = f"episode_{msg.episode:05d}_{msg.task or 'task'}_{msg.variant or 'default'}_seed{msg.seed}.mcap"
            for episode in self.episodes:  # a START also ends an episode whose END never came
                if episode.end_ns is None:
                    episode.end_ns = stamp - 1
            self.episodes.append(_Episode(stamp, BagWriter(self.out_dir / name)))
            self.get_logger().info(f"episode {msg.episode}: writing {name}")
        if self.cfg.split_by_episode and msg.event == convert.EPISODE_END:
            for episode in self.episodes:
                if episode.end_ns is None and episode.start_ns <= stamp:
                    episode.end_ns = stamp
        self.queue.append((time.monotonic(), stamp, self.cfg.flora.episode_event, data))
        self.types.setdefault(self.cfg.flora.episode_event, ("flora_msgs/msg/EpisodeEvent", True))

    def flush(self, everything: bool = False) -> None:
        cutoff = time.monotonic() - self.cfg.hold_s
        while self.queue and (everything or self.queue[0][0] <= cutoff):
            _, stamp, topic, data = self.queue.popleft()
            writer = self.run_bag or self._writer_for(stamp)
            if writer is None:
                self.unassigned += 1
                continue
            writer.write_serialized(topic, self.types[topic][0], data, stamp)
        for episode in list(self.episodes):
            # Close once nothing still waiting belongs to it (its END event itself waits hold_s).
            if episode.end_ns is not None and all(stamp > episode.end_ns for _, stamp, _, _ in self.queue):
                episode.writer.close()
                self.episodes.remove(episode)
                self.get_logger().info(f"closed {episode.writer.path} ({episode.writer.message_count} messages)")

    def _writer_for(self, stamp: int) -> BagWriter | None:
        for episode in reversed(self.episodes):
            if episode.start_ns <= stamp and (episode.end_ns is None or stamp <= episode.end_ns):
                return episode.writer
        return None

    def close(self) -> None:
        self.flush(everything=True)
        for episode in self.episodes:
            episode.writer.close()
        if self.run_bag is not None:
            self.run_bag.close()


def main() -> int:
    return run_node(RecorderNode)


if __name__ == "__main__":
    raise SystemExit(main())
