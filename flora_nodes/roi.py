"""``roi``: RgbdFrame + EpisodeEvent → one RoiArray per episode, relocated on the episode's first frame.

The first frame of an episode is the first one stamped at or after its START (the rule of
:class:`flora.flow.episodes.EpisodeFlow`, which the tracker applies too), and relocation is
``FlowGenerator.relocate`` — the table fit and relocator the tracker would run itself — wrapped
by :class:`flora.flow.episodes.EpisodeRelocation`. The RoiArray's header stamp is that frame's
stamp; its ``episode`` counter is the START's. A tracker with ``roi_source: topic`` starts its
episode from it on exactly that frame.

QoS: RoiArray is reliable and transient-local (the last ``keep_episodes`` arrays are kept), so a
tracker that joins late still gets the current episode's RoIs.

Failure: when relocation fails the node logs the RoI and its score as an error and publishes an
RoiArray with **no RoIs** for that episode: the explicit "this episode has no RoIs" a tracker in
topic mode needs to stop holding frames for it (it then skips the episode, as on a failed
relocation of its own). A START arriving after its first frame is handled as in the tracker:
recent frames are kept and looked at again.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from flora.flow.generator import FlowConfig
from flora.robot.topics import FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, episode_event_qos, run_node
from flora_nodes.recorder import cdr_header_stamp

REPLAY_FRAMES = 30  # recent frames kept for a START that arrives after them


def roi_qos(keep_episodes: int) -> QoSProfile:
    """RoiArray QoS of both ends: reliable, transient-local (a late subscriber gets recent episodes)."""
    return QoSProfile(depth=keep_episodes, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class RoiNodeConfig:
    """Parameters of the ``roi`` node (``flow.*``: the table fit, as in the tracker's FlowConfig)."""

    roi_spec: str = ""  # path of the task's RoI spec (flora roi from-sim / make)
    relocator: str = "sift"  # "sift" or "dinov2"
    dino_weights: str = ""  # local DINOv2 weights directory for relocator=dinov2
    keep_episodes: int = 4  # RoiArrays kept for late subscribers (transient-local depth)
    rerun: str = ""  # path of an .rrd file to log frames and RoI boxes to (empty: off)
    flow: FlowConfig = field(default_factory=FlowConfig)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.relocator not in ("sift", "dinov2"):
            raise ValueError(f"relocator must be 'sift' or 'dinov2', got {self.relocator!r}")
        if self.keep_episodes < 1:
            raise ValueError(f"keep_episodes must be >= 1, got {self.keep_episodes}")


def make_relocator(name: str, dino_weights: str):
    """The relocation back end a node's ``relocator`` parameter names (None: the generator's SIFT default)."""
    if name == "dinov2":
        from flora.flow.dino import DinoRelocator

        return DinoRelocator(dino_weights)
    if name != "sift":
        raise ValueError(f"relocator must be 'sift' or 'dinov2', got {name!r}")
    return None


class RoiNode(Node):
    def __init__(self) -> None:
        super().__init__("roi")
        from flora_msgs.msg import EpisodeEvent, RgbdFrame, RoiArray

        from flora.flow.episodes import EpisodeRelocation
        from flora.flow.generator import FlowGenerator
        from flora.flow.roi import RoiSpec

        self.cfg = declare_dataclass_parameters(self, RoiNodeConfig)
        if not self.cfg.roi_spec:
            raise ValueError("parameter 'roi_spec' (path of the task's RoI spec) is required")
        spec = RoiSpec.load(self.cfg.roi_spec)
        generator = FlowGenerator(spec, self.cfg.flow, make_relocator(self.cfg.relocator, self.cfg.dino_weights))
        self.relocation = EpisodeRelocation(generator)
        self.recent: deque = deque(maxlen=REPLAY_FRAMES)
        self.published = 0
        self.failures = 0
        self.viz = None
        if self.cfg.rerun:
            from flora.viz import RerunLog

            self.viz = RerunLog(self.cfg.rerun, "flora_roi")
        qos = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(RoiArray, self.cfg.flora.rois, roi_qos(self.cfg.keep_episodes))
        # Raw: only an episode's first frame is deserialised; every other frame costs a look at its stamp.
        self.rgbd_type = RgbdFrame
        self.create_subscription(RgbdFrame, self.cfg.flora.rgbd, self.on_frame, qos, raw=True)
        self.create_subscription(EpisodeEvent, self.cfg.flora.episode_event, self.on_event, episode_event_qos())
        self.get_logger().info(f"RoI spec {self.cfg.roi_spec} ({', '.join(spec.names)}), {self.cfg.relocator} "
                               f"relocation on each START; {self.cfg.flora.rgbd} → {self.cfg.flora.rois}")

    def on_event(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        self.relocation.on_event(msg.event, msg.episode, stamp)
        if msg.event == convert.EPISODE_START:
            late = [(s, data) for s, data in self.recent if s >= stamp]
            self.recent.clear()
            for frame_stamp, data in late:
                if self.process(frame_stamp, data):
                    break

    def on_frame(self, data: bytes) -> None:
        stamp = cdr_header_stamp(data)
        self.recent.append((stamp, data))
        self.process(stamp, data)

    def process(self, stamp: int, data: bytes) -> bool:
        """Relocate when this frame starts an episode; True when it did (or tried)."""
        if self.relocation.starting_episode(stamp) is None:
            return False  # most frames: not an episode's first, so never deserialised
        msg = deserialize_message(data, self.rgbd_type)
        try:
            rgb = sensors.image_from_msg(msg.color)
            depth = sensors.image_from_msg(msg.depth)
            intrinsics = sensors.intrinsics_from_camera_info(msg.camera_info)
        except ValueError as exc:
            self.get_logger().error(f"frame {stamp}: {exc}; skipped")
            return False
        outcome = self.relocation.on_frame(rgb, depth, intrinsics, stamp)
        if outcome is None:
            return False
        if outcome.rois is None:
            self.failures += 1
            self.get_logger().error(f"episode {outcome.episode} frame {stamp}: {outcome.error}; "
                                    "publishing an RoiArray without RoIs (the episode is skipped)")
            self.pub.publish(convert.to_ros("flora_msgs/msg/RoiArray", convert.roi_array_fields(
                [], [], [], stamp, outcome.episode, 0)))
            return True
        rois = outcome.rois
        self.pub.publish(convert.to_ros("flora_msgs/msg/RoiArray", convert.roi_array_fields(
            list(rois), [[r.box.x, r.box.y, r.box.w, r.box.h] for r in rois.values()],
            [r.confidence for r in rois.values()], stamp, outcome.episode, 0,
            methods=[r.method for r in rois.values()], masks=[r.mask for r in rois.values()])))
        self.published += 1
        self.get_logger().info(f"episode {outcome.episode} frame {stamp}: relocated " + ", ".join(
            f"{n} ({r.method}, {r.confidence:.2f})" for n, r in rois.items()))
        if self.viz is not None:
            try:
                self.viz.frame(stamp, rgb, depth)
                self.viz.rois(stamp, rois)
            except Exception as exc:  # logging must never stop relocation
                self.get_logger().warning(f"rerun logging failed: {exc}")
        return True

    def close(self) -> None:
        if self.viz is not None:
            self.viz.close()


def main() -> int:
    return run_node(RoiNode)


if __name__ == "__main__":
    raise SystemExit(main())
