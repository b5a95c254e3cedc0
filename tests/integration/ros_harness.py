"""An rclpy participant inside the test process (in the test's private domain), to talk to nodes under test."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from launch_scripts.launcher import Graph, GraphLauncher

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


class TestParticipant:
    __test__ = False  # not a test class, despite the name
    """A node of our own: subscribe and record, publish, call services, spin until a condition holds."""

    def __init__(self, domain_id: int, name: str = "test_participant") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[Any]] = {}
        self.recorders: dict[str, Any] = {}
        self.launchers: list[GraphLauncher] = []

    def watch(self, launcher: GraphLauncher) -> GraphLauncher:
        """Fail waits at once (naming the node) when a required node of this graph dies."""
        self.launchers.append(launcher)
        return launcher

    def record(self, msg_type: type, topic: str) -> list[Any]:
        messages = self.received.setdefault(topic, [])
        self.recorders[topic] = self.node.create_subscription(msg_type, topic, messages.append, RELIABLE)
        return messages

    def recording_from(self, topic: str) -> int:
        """How many publishers a recorded topic's subscription is matched with: a message a node sends before
        the match is lost to the recording (seen under load, when discovery lags the node's start)."""
        return self.recorders[topic].get_publisher_count()

    def publisher(self, msg_type: type, topic: str, qos: QoSProfile = RELIABLE):
        return self.node.create_publisher(msg_type, topic, qos)

    def event_publisher(self):
        """EpisodeEvent out with the QoS the nodes' event subscriptions ask for (transient-local)."""
        from flora_msgs.msg import EpisodeEvent

        from flora_nodes.node_support import episode_event_qos

        return self.publisher(EpisodeEvent, "/flora/episode_event", episode_event_qos())

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str | Callable[[], str]) -> None:
        """Spin until ``condition``; ``what`` names it in the error (a callable: read when it fails, with counts)."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            for launcher in self.launchers:
                if launcher.poll():
                    raise RuntimeError(f"while waiting for {what() if callable(what) else what}: {launcher.failure}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout_s} s waiting for {what() if callable(what) else what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def warm_up(self, send: Callable[[int], None], answered: Callable[[int], bool], timeout_s: float, what: str,
                patience_s: float = 0.5) -> int:
        """Send warm-up episodes 1, 2, … (``send(episode)``), a new one each try, until one is ``answered``;
        returns its number (the test's own episodes follow it).

        Discovery can report a topic before every link of a chain has matched, and a message sent into that
        gap is lost (seen under load). A node that missed an episode's first frame does not score that
        episode, so a retry must be a new episode, not the same frames again."""
        episode = 0
        deadline = time.monotonic() + timeout_s
        while episode == 0 or not answered(episode):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no warm-up episode reached {what} in {timeout_s} s ({episode} sent)")
            episode += 1
            send(episode)
            self.spin_for(patience_s)
        return episode

    def call(self, srv_type: type, name: str, request: Any, timeout_s: float = 20.0) -> Any:
        client = self.node.create_client(srv_type, name)
        self.spin_until(lambda: client.service_is_ready(), timeout_s, f"service {name}")
        future = client.call_async(request)
        self.spin_until(future.done, timeout_s, f"a reply from {name}")
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def launch(nodes: list[dict], log_dir, ros_env: dict) -> GraphLauncher:
    """Start a graph of real node processes in the test's domain (the caller stops it)."""
    launcher = GraphLauncher(Graph.from_dict({"nodes": nodes}), log_dir, domain_id=int(ros_env["ROS_DOMAIN_ID"]),
                             echo=False)
    launcher.start()
    return launcher


def node_log(launcher: GraphLauncher, name: str) -> str:
    return (launcher.log_dir / f"{name}.log").read_text()
