"""``camera``: a RealSense-style driver's colour, aligned depth and camera_info → one RgbdFrame per frame.

Works on a live driver or a bag replay alike. Colour may be ``rgb8`` or ``bgr8``; depth
``16UC1`` (millimetres, RealSense) or ``32FC1`` (metres, the sim) — passed through unchanged,
consumers decode both (``flora_msgs_py.sensors.image_from_msg``). Pairing is by stamp
(:class:`flora.sync.RgbdSynchronizer`): frames whose parts never arrive, stale stamps and gaps at
the expected rate are counted and logged, never forwarded half-built.

QoS: ``reliability`` is ``reliable`` for the lockstep sim (a lost frame would stall it) and
``best_effort`` for a RealSense driver (which publishes best-effort sensor data).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.topics import CameraTopics, FloraTopics
from flora.sync import RgbdSynchronizer, SyncConfig
from flora_msgs_py import convert
from flora_nodes.node_support import declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class CameraNodeConfig:
    """Parameters of the ``camera`` node."""

    reliability: str = "reliable"  # "reliable" (sim, bags) or "best_effort" (a RealSense driver)
    report_period_s: float = 5.0  # how often frame statistics are logged
    sync: SyncConfig = field(default_factory=SyncConfig)
    camera: CameraTopics = field(default_factory=CameraTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability must be 'reliable' or 'best_effort', got {self.reliability!r}")


class CameraNode(Node):
    def __init__(self) -> None:
        super().__init__("camera")
        from flora_msgs.msg import RgbdFrame
        from sensor_msgs.msg import CameraInfo, Image

        self.cfg = declare_dataclass_parameters(self, CameraNodeConfig)
        self.sync = RgbdSynchronizer(self.cfg.sync)
        reliability = ReliabilityPolicy.RELIABLE if self.cfg.reliability == "reliable" else \
            ReliabilityPolicy.BEST_EFFORT
        qos_in = QoSProfile(depth=30, reliability=reliability)
        qos_out = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
        self.rgbd_type = RgbdFrame
        self.pub = self.create_publisher(RgbdFrame, self.cfg.flora.rgbd, qos_out)
        c = self.cfg.camera
        self.create_subscription(Image, c.color, lambda m: self.emit(self.sync.add_color(convert.stamp_ns_of(m), m)),
                                 qos_in)
        self.create_subscription(Image, c.depth, lambda m: self.emit(self.sync.add_depth(convert.stamp_ns_of(m), m)),
                                 qos_in)
        self.create_subscription(CameraInfo, c.camera_info, lambda m: self.emit(self.sync.add_camera_info(m)), qos_in)
        self.create_timer(self.cfg.report_period_s, self.report)
        self.get_logger().info(f"{c.color} + {c.depth} + {c.camera_info} → {self.cfg.flora.rgbd} "
                               f"({self.cfg.reliability})")

    def emit(self, frames) -> None:
        for parts in frames:
            msg = self.rgbd_type()
            msg.header = parts.color.header
            msg.color, msg.depth, msg.camera_info = parts.color, parts.depth, parts.camera_info
            self.pub.publish(msg)

    def report(self) -> None:
        s = self.sync.stats
        if s.dropped_color or s.dropped_depth or s.stale or s.gap_frames:
            self.get_logger().warning(
                f"frames: {s.emitted} forwarded, {s.dropped_color} colour and {s.dropped_depth} depth without a "
                f"partner, {s.stale} stale stamps, {s.gap_frames} missing from the sequence")
        else:
            self.get_logger().info(f"frames: {s.emitted} forwarded, none lost")


def main() -> int:
    return run_node(CameraNode)


if __name__ == "__main__":
    raise SystemExit(main())
