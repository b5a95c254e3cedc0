"""``camera``: a RealSense-style driver's colour, aligned depth and camera_info → one RgbdFrame per frame.

Works on a live driver or a bag replay alike; topic names are parameters (``camera.*``). Colour
may be ``rgb8`` or ``bgr8``; depth ``16UC1`` (millimetres, a RealSense driver's aligned depth) or
``32FC1`` (metres, the sim). With ``normalize`` (default) every RgbdFrame leaves as ``rgb8`` colour
and ``32FC1`` depth in metres (no reading = NaN), so the tracker, the recorder and offline tools see
one format whatever the camera. Pairing is by stamp (:class:`flora.sync.RgbdSynchronizer`): frames
whose parts never arrive, stale stamps (at or before a frame already forwarded), gaps at the
expected rate and malformed frames (unknown encoding, colour/depth/intrinsics sizes that disagree)
are counted (as are rewinds: stamps jumping back by ``sync.rewind_s``, a new stream), logged and
published as ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` every ``report_period_s``; a
frame is never forwarded half-built.

QoS: ``reliability`` is ``reliable`` for the lockstep sim (a lost frame would stall it) and
``best_effort`` for a RealSense driver (which publishes best-effort sensor data).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.topics import CameraTopics, FloraTopics
from flora.sync import RgbdParts, RgbdSynchronizer, SyncConfig
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node

COLOR_ENCODINGS = ("rgb8", "bgr8")
DEPTH_ENCODINGS = ("32FC1", "16UC1")


@dataclass(frozen=True)
class CameraNodeConfig:
    """Parameters of the ``camera`` node."""

    reliability: str = "reliable"  # "reliable" (sim, bags) or "best_effort" (a RealSense driver)
    normalize: bool = True  # forward rgb8 + 32FC1 metres whatever comes in (False: pass through unchanged)
    report_period_s: float = 5.0  # how often frame statistics are logged and published on /diagnostics
    rerun: str = ""  # path of an .rrd file every forwarded frame is logged to (flora.viz; empty: off)
    sync: SyncConfig = field(default_factory=SyncConfig)
    camera: CameraTopics = field(default_factory=CameraTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability must be 'reliable' or 'best_effort', got {self.reliability!r}")
        if not self.report_period_s > 0:
            raise ValueError(f"report_period_s must be positive, got {self.report_period_s}")


def frame_problem(parts: RgbdParts) -> str | None:
    """Why a paired frame cannot be used (None: it can): encodings and sizes must agree."""
    color, depth, info = parts.color, parts.depth, parts.camera_info
    if color.encoding not in COLOR_ENCODINGS:
        return f"colour encoding {color.encoding!r} (expected one of {', '.join(COLOR_ENCODINGS)})"
    if depth.encoding not in DEPTH_ENCODINGS:
        return f"depth encoding {depth.encoding!r} (expected one of {', '.join(DEPTH_ENCODINGS)})"
    if (color.width, color.height) != (depth.width, depth.height):
        return (f"colour is {color.width}x{color.height} but depth {depth.width}x{depth.height} "
                "(is depth aligned to colour?)")
    if (info.width, info.height) != (color.width, color.height):
        return f"camera_info is for {info.width}x{info.height}, the images are {color.width}x{color.height}"
    try:
        sensors.intrinsics_from_camera_info(info)
    except ValueError as exc:
        return str(exc)
    return None


class CameraNode(Node):
    def __init__(self) -> None:
        super().__init__("camera")
        from diagnostic_msgs.msg import DiagnosticArray
        from flora_msgs.msg import RgbdFrame
        from sensor_msgs.msg import CameraInfo, Image

        self.cfg = declare_dataclass_parameters(self, CameraNodeConfig)
        self.sync = RgbdSynchronizer(self.cfg.sync)
        self.rejected = 0
        reliability = ReliabilityPolicy.RELIABLE if self.cfg.reliability == "reliable" else \
            ReliabilityPolicy.BEST_EFFORT
        qos_in = QoSProfile(depth=30, reliability=reliability)
        qos_out = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
        self.rgbd_type = RgbdFrame
        self.image_type = Image
        self.diagnostics_type = DiagnosticArray
        self.pub = self.create_publisher(RgbdFrame, self.cfg.flora.rgbd, qos_out)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        c = self.cfg.camera
        self.create_subscription(Image, c.color, lambda m: self.emit(self.sync.add_color(convert.stamp_ns_of(m), m)),
                                 qos_in)
        self.create_subscription(Image, c.depth, lambda m: self.emit(self.sync.add_depth(convert.stamp_ns_of(m), m)),
                                 qos_in)
        self.create_subscription(CameraInfo, c.camera_info, lambda m: self.emit(self.sync.add_camera_info(m)), qos_in)
        self.viz = None
        if self.cfg.rerun:
            from flora.viz import RerunLog

            self.viz = RerunLog(self.cfg.rerun, "flora_camera")
        self.create_timer(self.cfg.report_period_s, self.report)
        self.get_logger().info(f"{c.color} + {c.depth} + {c.camera_info} → {self.cfg.flora.rgbd} "
                               f"({self.cfg.reliability}{', as rgb8 + 32FC1 metres' if self.cfg.normalize else ''})")

    def emit(self, frames: list[RgbdParts]) -> None:
        for parts in frames:
            problem = frame_problem(parts)
            if problem is not None:
                self.rejected += 1
                self.get_logger().error(f"frame {parts.stamp_ns} rejected: {problem}", throttle_duration_sec=2.0)
                continue
            msg = self.rgbd_type()
            msg.header = parts.color.header
            msg.color, msg.depth, msg.camera_info = parts.color, parts.depth, parts.camera_info
            if self.cfg.normalize:
                msg.color, msg.depth = self.normalized(parts)
            self.pub.publish(msg)
            if self.viz is not None:
                try:
                    self.viz.frame(parts.stamp_ns, sensors.image_from_msg(msg.color), sensors.image_from_msg(msg.depth))
                except Exception as exc:  # logging must never stop the camera
                    self.get_logger().warning(f"rerun logging failed: {exc}")

    def close(self) -> None:
        if self.viz is not None:
            self.viz.close()

    def normalized(self, parts: RgbdParts):
        """rgb8 colour and 32FC1 metric depth; images already in those encodings pass as they are."""
        color, depth = parts.color, parts.depth
        frame_id = color.header.frame_id
        if color.encoding != "rgb8":
            color = convert.to_ros("sensor_msgs/msg/Image", sensors.rgb_image_fields(
                sensors.image_from_msg(color), parts.stamp_ns, frame_id))
        if depth.encoding != "32FC1":
            depth = convert.to_ros("sensor_msgs/msg/Image", sensors.depth_image_fields(
                sensors.image_from_msg(depth), parts.stamp_ns, depth.header.frame_id or frame_id))
        return color, depth

    def counts(self) -> dict[str, int]:
        s = self.sync.stats
        return {"forwarded": s.emitted - self.rejected, "rejected": self.rejected, "dropped_color": s.dropped_color,
                "dropped_depth": s.dropped_depth, "stale": s.stale, "gap_frames": s.gap_frames,
                "missing_info": s.missing_info, "rewinds": s.rewinds}

    def report(self) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

        n = self.counts()
        lost = n["rejected"] or n["dropped_color"] or n["dropped_depth"] or n["stale"] or n["gap_frames"]
        text = (f"frames: {n['forwarded']} forwarded, {n['rejected']} rejected, {n['dropped_color']} colour and "
                f"{n['dropped_depth']} depth without a partner, {n['stale']} stale stamps, {n['gap_frames']} "
                "missing from the sequence")
        if lost:  # two call sites: rclpy refuses one call site logging at two severities
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
                                  name=f"{self.get_name()}: rgbd frames", message=text,
                                  hardware_id=self.cfg.camera.color,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in n.items()])
        array = self.diagnostics_type()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self.pub_diagnostics.publish(array)


def main() -> int:
    return run_node(CameraNode)


if __name__ == "__main__":
    raise SystemExit(main())
