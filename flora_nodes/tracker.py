"""``tracker``: RgbdFrame + EpisodeEvent → FlowState per frame (and RoiArray on each episode's first frame).

It drives :class:`flora.flow.episodes.EpisodeFlow` around a :class:`flora.flow.generator.FlowGenerator`
— exactly what ``flora flow extract`` does on a bag — so live and replayed flows agree. On an
episode's first frame the generator relocates the spec's RoIs (failing loudly, logged with the RoI
and its score), seeds keypoints and builds the canonical frame; every later frame is tracked.

Events and frames travel on different topics: a START can arrive after the first frame of its
episode. Frames that fell outside any episode are kept briefly and replayed when a START covering
them arrives, so the first frame is never lost (in lockstep the sim would wait for it forever). A
frame first taken as the end of the previous episode is published again under the new one;
consumers go by the ``episode`` counter and drop the stale copy.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.flow.generator import FlowConfig
from flora.robot.topics import FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node

REPLAY_FRAMES = 30  # recent frames kept for a START that arrives after them


@dataclass(frozen=True)
class TrackerNodeConfig:
    """Parameters of the ``tracker`` node (``flow.*`` are the Flow-Generator's, see FlowConfig)."""

    roi_spec: str = ""  # path of the task's RoI spec (flora roi from-sim / make)
    relocator: str = "sift"  # "sift" or "dinov2"
    dino_weights: str = ""  # local DINOv2 weights directory for relocator=dinov2
    flow: FlowConfig = field(default_factory=FlowConfig)
    flora: FloraTopics = field(default_factory=FloraTopics)


class TrackerNode(Node):
    def __init__(self) -> None:
        super().__init__("tracker")
        from flora_msgs.msg import EpisodeEvent, FlowState, RgbdFrame, RoiArray

        from flora.flow.episodes import EpisodeFlow
        from flora.flow.generator import FlowGenerator
        from flora.flow.roi import RoiSpec

        self.cfg = declare_dataclass_parameters(self, TrackerNodeConfig)
        if not self.cfg.roi_spec:
            raise ValueError("parameter 'roi_spec' (path of the task's RoI spec) is required")
        relocator = None
        if self.cfg.relocator == "dinov2":
            from flora.flow.dino import DinoRelocator

            relocator = DinoRelocator(self.cfg.dino_weights)
        elif self.cfg.relocator != "sift":
            raise ValueError(f"relocator must be 'sift' or 'dinov2', got {self.cfg.relocator!r}")
        spec = RoiSpec.load(self.cfg.roi_spec)
        self.episodes = EpisodeFlow(FlowGenerator(spec, self.cfg.flow, relocator), implicit_start=False)
        self.recent: deque = deque(maxlen=REPLAY_FRAMES)
        self.frames = 0
        self.failures = 0
        qos = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_flow = self.create_publisher(FlowState, self.cfg.flora.flow, qos)
        self.pub_rois = self.create_publisher(RoiArray, self.cfg.flora.rois, qos)
        self.create_subscription(RgbdFrame, self.cfg.flora.rgbd, self.on_frame, qos)
        self.create_subscription(EpisodeEvent, self.cfg.flora.episode_event, self.on_event, qos)
        self.get_logger().info(f"RoI spec {self.cfg.roi_spec} ({', '.join(spec.names)}), {self.cfg.relocator} "
                               f"relocation; {self.cfg.flora.rgbd} → {self.cfg.flora.flow}")

    def on_event(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        self.episodes.on_event(msg.event, msg.episode, stamp)
        if msg.event == convert.EPISODE_START:
            # Frames of this episode that arrived before its START went nowhere or into the old
            # episode: run them again, now as the new episode's first frames.
            late = [m for m in self.recent if convert.stamp_ns_of(m) >= stamp]
            self.recent.clear()
            for frame in late:
                self.process(frame)

    def on_frame(self, msg) -> None:
        self.recent.append(msg)
        self.process(msg)

    def process(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        try:
            rgb = sensors.image_from_msg(msg.color)
            depth = sensors.image_from_msg(msg.depth)
            intrinsics = sensors.intrinsics_from_camera_info(msg.camera_info)
        except ValueError as exc:
            self.get_logger().error(f"frame {stamp}: {exc}; skipped")
            return
        outcome = self.episodes.on_frame(rgb, depth, intrinsics, stamp)
        if outcome is None:
            return
        if outcome.error:
            self.failures += 1
            level = self.get_logger().warning if outcome.stale else self.get_logger().error
            level(f"episode {outcome.episode} frame {stamp}: {outcome.error}")
            return
        self.frames += 1
        if outcome.started:
            rois = self.episodes.generator.rois
            self.pub_rois.publish(convert.to_ros("flora_msgs/msg/RoiArray", convert.roi_array_fields(
                list(rois), [[r.box.x, r.box.y, r.box.w, r.box.h] for r in rois.values()],
                [r.confidence for r in rois.values()], stamp, outcome.episode, 0,
                methods=[r.method for r in rois.values()], masks=[r.mask for r in rois.values()])))
            self.get_logger().info(f"episode {outcome.episode}: relocated " + ", ".join(
                f"{n} ({r.method}, {r.confidence:.2f})" for n, r in rois.items()))
        self.pub_flow.publish(convert.to_ros("flora_msgs/msg/FlowState", convert.flow_state_fields(
            outcome.flow, stamp, outcome.episode, outcome.step, frame_id=outcome.flow.canonical_frame_id)))


def main() -> int:
    return run_node(TrackerNode)


if __name__ == "__main__":
    raise SystemExit(main())
