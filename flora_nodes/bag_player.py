"""``bag_player``: replays an MCAP bag onto its recorded topics, then exits 0.

Messages are re-published as the CDR bytes stored in the bag (``Publisher.publish(bytes)``):
nothing is decoded or re-encoded, so header stamps stay exactly as recorded — which is what lets
``camera`` pair colour with depth and ``tracker`` assign frames to episodes on a replay as on the
live graph. Pacing follows the recorded log times, scaled by ``rate`` (2.0 = twice real time);
``rate`` 0 publishes without pauses. Publishers keep every message until each reliable
subscriber has it (history KEEP_ALL), so the player never overwrites a message a slow subscriber
still needs; a subscriber whose own queue is shorter than its backlog can still drop messages
there, as with any publisher — use a rate a consumer can keep up with when every frame matters.
Before exiting, the player waits (at most ``ack_timeout_s``) until the subscribers acknowledged
everything.

Before playing, the player creates one publisher per topic, waits until each topic in
``wait_for`` has a subscriber (at most ``wait_timeout_s``; then it fails naming the topics nobody
listens to), and waits ``start_delay_s`` more: discovery completes on the publisher's side first,
and a (volatile) subscriber that has not matched the publisher yet loses the first messages.
EpisodeEvent topics are played with the events' own QoS (transient-local,
:func:`flora_nodes.node_support.episode_event_qos`), so a bag's START, its very first message,
reaches the roi and tracker nodes even when they match late; the player waits for each event to
be acknowledged before going on, so none is pushed out of the short event history, and that wait pauses
the playback's clock (the frames behind an event keep their pace, not follow it in a burst). A truncated bag (a
recording cut short by a crash) is played up to its last complete chunk, with a warning naming
the file. Remapping: ``remaps`` entries ``"/from:=/to"`` rename recorded topics (``wait_for``
names the published names); ROS' own ``-r`` rules apply on top. With ``main: true`` in a graph
file, the player's exit ends the graph. Exit code 1 (error logged): no such bag, a topic not in
it, a message type not installed, or nobody subscribed in time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from flora.bags import BagError, BagReader
from flora.playback import PlaybackClock
from flora_msgs_py import convert
from flora_nodes.node_support import declare_dataclass_parameters, episode_event_qos

NS_PER_S = 1_000_000_000
EPISODE_EVENT_TYPE = "flora_msgs/msg/EpisodeEvent"


@dataclass(frozen=True)
class BagPlayerConfig:
    """Parameters of the ``bag_player`` node."""

    bag: str = ""  # path of the MCAP bag to play (required)
    rate: float = 1.0  # speed relative to the recording; 0: no pauses (see the module docstring)
    topics: tuple[str, ...] = ()  # play only these recorded topics (empty: every topic in the bag)
    remaps: tuple[str, ...] = ()  # "/recorded:=/published" renames
    wait_for: tuple[str, ...] = ()  # published topics that must have a subscriber before playing
    wait_timeout_s: float = 30.0  # how long to wait for them before failing
    # Extra wait once the subscribers are there: the publisher sees a subscriber before that
    # subscriber has matched the publisher, and a volatile subscriber misses what comes before.
    start_delay_s: float = 2.0
    ack_timeout_s: float = 10.0  # how long to wait at the end for subscribers to acknowledge everything
    report_period_s: float = 2.0  # how often progress is logged

    def __post_init__(self) -> None:
        if self.rate < 0:
            raise ValueError(f"rate must be >= 0 (0: as fast as possible), got {self.rate}")
        if self.wait_timeout_s < 0 or self.start_delay_s < 0 or self.ack_timeout_s < 0:
            raise ValueError("wait_timeout_s, start_delay_s and ack_timeout_s must be >= 0")
        for entry in self.remaps:
            source, sep, target = entry.partition(":=")
            if not sep or not source or not target:
                raise ValueError(f"remaps entry {entry!r} is not '/recorded:=/published'")


def parse_remaps(remaps: tuple[str, ...]) -> dict[str, str]:
    return dict(entry.split(":=", 1) for entry in remaps)


def message_class(topic: str, type_name: str) -> type:
    try:
        return convert.ros_message_class(type_name)
    except ImportError as exc:
        raise ValueError(f"{topic} is {type_name!r}, which is not installed here ({exc}); "
                         "leave the topic out with the 'topics' parameter") from exc


class BagPlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("bag_player")
        self.cfg = declare_dataclass_parameters(self, BagPlayerConfig)
        if not self.cfg.bag:
            raise ValueError("parameter 'bag' (path of the MCAP bag to play) is required")
        self.reader = BagReader(self.cfg.bag)
        recorded = self.reader.topics()
        missing = [t for t in self.cfg.topics if t not in recorded]
        if missing:
            raise BagError(f"{self.cfg.bag}: topics {missing} are not in the bag (it has {sorted(recorded)})")
        played = {t: ty for t, ty in recorded.items() if not self.cfg.topics or t in self.cfg.topics}
        if not played:
            raise BagError(f"{self.cfg.bag}: no topics to play")
        remaps = parse_remaps(self.cfg.remaps)
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)
        # Publishers first, all of them: a publisher created at its first message would lose that
        # message to discovery.
        self.events = {t for t, ty in played.items() if ty == EPISODE_EVENT_TYPE}
        self.pubs = {t: self.create_publisher(message_class(t, ty), remaps.get(t, t),
                                              episode_event_qos() if t in self.events else qos)
                     for t, ty in played.items()}
        self.counts = dict.fromkeys(played, 0)
        self.get_logger().info(f"{self.cfg.bag}: {len(played)} topics at rate {self.cfg.rate:g} "
                               + ", ".join(f"{t}→{remaps[t]}" if t in remaps else t for t in played))

    def wait_for_subscribers(self) -> None:
        by_name = {pub.topic_name: pub for pub in self.pubs.values()}
        unknown = [t for t in self.cfg.wait_for if t not in by_name]
        if unknown:
            raise ValueError(f"wait_for topics {unknown} are not played (played: {sorted(by_name)})")
        deadline = time.monotonic() + self.cfg.wait_timeout_s
        while True:
            waiting = [t for t in self.cfg.wait_for if by_name[t].get_subscription_count() < 1]
            if not waiting:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"no subscriber on {waiting} after {self.cfg.wait_timeout_s:g} s; nothing played")
            time.sleep(0.02)
        if self.cfg.start_delay_s:
            time.sleep(self.cfg.start_delay_s)

    def play(self) -> int:
        """Publish every message at its recorded pace; returns the number published."""
        self.wait_for_subscribers()
        cfg = self.cfg
        ack = Duration(nanoseconds=int(cfg.ack_timeout_s * NS_PER_S))
        first_log: int | None = None
        clock = PlaybackClock(cfg.rate)
        next_report = time.monotonic() + cfg.report_period_s
        total = 0
        for m in self.reader.serialized(self.pubs):
            if first_log is None:
                first_log = m.log_time_ns
            bag_s = (m.log_time_ns - first_log) / NS_PER_S
            clock.wait_until(bag_s)
            self.pubs[m.topic].publish(m.data)
            if m.topic in self.events:
                # Waiting for the acknowledgement pauses the playback: a reader that lost the event gets it
                # again only at the writer's next heartbeat (seconds with Fast DDS), and the frames behind it
                # must not then go out in a burst (measured: 90 frames at once, the tracker's whole queue).
                with clock.paused():
                    acked = self.pubs[m.topic].wait_for_all_acked(ack)
                if not acked:
                    self.get_logger().warning(f"{m.topic}: an event not acknowledged within {cfg.ack_timeout_s:g} s")
            self.counts[m.topic] += 1
            total += 1
            if time.monotonic() >= next_report:
                next_report += cfg.report_period_s
                self.get_logger().info(f"played {total} messages, {bag_s:.1f} s of the bag")
        for topic, pub in self.pubs.items():  # the last messages must reach their readers before we exit
            if not pub.wait_for_all_acked(ack):
                self.get_logger().warning(f"{topic}: last messages not acknowledged within {cfg.ack_timeout_s:g} s")
        if self.reader.truncated:
            self.get_logger().warning(f"{cfg.bag}: truncated or corrupt; played the {total} messages before the cut")
        self.get_logger().info(f"done: {total} messages in {clock.elapsed():.1f} s of playback ("
                               + ", ".join(f"{t}: {n}" for t, n in self.counts.items()) + ")")
        return total


def main(args: list[str] | None = None) -> int:
    """Play the bag once and exit: 0 when it was played, 1 when it could not be (the error is logged)."""
    import logging
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    rclpy.init(args=list(sys.argv if args is None else args))
    node = None
    try:
        node = BagPlayerNode()
        node.play()
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except (BagError, TimeoutError, ValueError, OSError) as exc:
        if node is not None:
            node.get_logger().error(str(exc))
        else:
            print(f"bag_player: {exc}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
