"""``success``: the sparse reward R on hardware — SuccessSignal per frame from a chosen source.

Clocked by PotentialState (one per camera frame, the frames the reward node scores): each gets a
``flora_msgs/SuccessSignal`` with the same header stamp, episode and step, ``source`` naming where
the verdict came from. The sources and their trade-offs are in :mod:`flora.robot.success`:
``operator_topic`` (std_msgs/Bool on ``/flora/operator/success``), ``operator_key`` (``s`` or Enter
on this node's terminal), ``potential_dwell`` (the final milestone held for ``dwell_s``) and
``classifier`` (std_msgs/Bool or Float32 on ``classifier_topic``). With ``sim_franka``, set its
``publish_success:=false`` so this node is the only source. ``clock:=camera`` answers each colour
image instead (recording demonstrations, when no reward exists yet; episodes from EpisodeEvent).
"""

from __future__ import annotations

import sys
import threading
import time

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.success import SuccessConfig, SuccessJudge, parse_operator_key
from flora.robot.topics import FloraTopics
from flora_msgs_py import convert
from flora_nodes.node_support import declare_dataclass_parameters, episode_event_qos, run_node


class SuccessNode(Node):
    def __init__(self) -> None:
        super().__init__("success")
        from flora_msgs.msg import PotentialState, SuccessSignal
        from std_msgs.msg import Bool, Float32

        # Parameters: SuccessConfig's fields (`source:=operator_topic`) and FloraTopics' under `flora.`.
        judge_cfg = declare_dataclass_parameters(self, SuccessConfig)
        flora = declare_dataclass_parameters(self, FloraTopics, prefix="flora.")
        final = judge_cfg.final_potential
        if judge_cfg.source == "potential_dwell" and final == 0:
            from flora.artifact import RewardArtifact

            final = RewardArtifact.load(judge_cfg.artifact).shaping_config().phi_max  # the K-th milestone
        self.judge = SuccessJudge(judge_cfg, final_potential=final)
        self.signals = 0
        self.successes = 0  # times the verdict turned to success (a classifier's can drop and come back)
        self.verdict: tuple[int | None, bool] = (None, False)  # (episode, its last verdict)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(SuccessSignal, flora.success, qos)
        if judge_cfg.clock == "potential":
            self.create_subscription(PotentialState, flora.potential, self.on_potential, qos)
        else:  # demonstrations: a signal per camera frame, episodes from EpisodeEvent START (1 before any)
            from flora_msgs.msg import EpisodeEvent
            from sensor_msgs.msg import Image

            self.starts: list[tuple[int, int]] = []  # (START stamp, episode)
            self.camera_episode, self.camera_step = None, 0
            self.last_image_stamp: int | None = None
            self.create_subscription(Image, judge_cfg.camera_topic, self.on_image,
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
            self.create_subscription(EpisodeEvent, flora.episode_event, self.on_episode_event,
                                     episode_event_qos())
        source = judge_cfg.source
        if source == "operator_topic":
            self.create_subscription(Bool, flora.operator_success, lambda m: self.on_operator(bool(m.data)), qos)
            where = flora.operator_success
        elif source == "classifier":
            kind = Bool if judge_cfg.classifier_type == "bool" else Float32
            self.create_subscription(kind, judge_cfg.classifier_topic, self.on_classifier, qos)
            where = f"{judge_cfg.classifier_topic} ({judge_cfg.classifier_type}, ≥ {judge_cfg.classifier_threshold})"
        elif source == "operator_key":
            threading.Thread(target=self._read_keys, daemon=True).start()
            where = "this terminal (type s or press Enter when the episode succeeded)"
        else:
            where = f"{flora.potential} ≥ {final:g} for {judge_cfg.dwell_s} s"
        self.get_logger().info(f"success from {source}: {where} → {flora.success}")

    def on_operator(self, declared: bool) -> None:
        if declared:
            self.get_logger().info(f"operator: episode {self.judge.episode} declared successful")
        self.judge.operator(declared)

    def on_classifier(self, msg) -> None:
        self.judge.classifier(float(msg.data), now=time.monotonic())

    def _read_keys(self) -> None:
        if not sys.stdin or not sys.stdin.isatty():
            self.get_logger().warning("operator_key reads this process's stdin, which is not a terminal; "
                                      "run the node in its own terminal, or use source:=operator_topic")
        for line in sys.stdin:
            if parse_operator_key(line):
                self.on_operator(True)

    def on_potential(self, msg) -> None:
        self.judge_frame(msg.episode, msg.step, convert.stamp_ns_of(msg), float(msg.potential), bool(msg.valid))

    def on_episode_event(self, msg) -> None:
        if msg.event == msg.START:
            self.starts.append((convert.stamp_ns_of(msg), int(msg.episode)))
            self.starts.sort()

    def on_image(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        if self.last_image_stamp is not None and stamp <= self.last_image_stamp:
            return  # a repeated or stale frame gets no second signal
        self.last_image_stamp = stamp
        episode = next((e for s, e in reversed(self.starts) if s <= stamp), 1)  # the frame rule of EpisodeEvent
        self.camera_step = 0 if episode != self.camera_episode else self.camera_step + 1
        self.camera_episode = episode
        self.judge_frame(episode, self.camera_step, stamp, 0.0, False)

    def judge_frame(self, episode: int, step: int, stamp: int, potential: float, valid: bool) -> None:
        was = self.verdict == (episode, True)
        success = self.judge.frame(episode, step, stamp, potential, valid, now=time.monotonic())
        self.verdict = (episode, success)
        if success and not was:
            self.successes += 1
            self.get_logger().info(f"episode {episode}: success at step {step} ({self.judge.config.source})")
        self.pub.publish(convert.to_ros("flora_msgs/msg/SuccessSignal", convert.success_signal_fields(
            success, self.judge.config.source, stamp, episode, step)))
        self.signals += 1


def main() -> int:
    return run_node(SuccessNode)


if __name__ == "__main__":
    raise SystemExit(main())
