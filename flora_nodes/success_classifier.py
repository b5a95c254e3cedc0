"""``success_classifier``: colour image → success score (std_msgs/Float32), for the ``success`` node.

Runs a classifier from ``flora success train`` (:mod:`flora.learning.success_classifier`) on every
colour image and publishes its score in [0, 1] on ``out_topic`` — the ``success`` node's default
``classifier_topic``; run that node with ``source:=classifier classifier_type:=float32`` (and the
same ``classifier_threshold`` as the classifier's, 0.5 unless trained otherwise). A frame the
classifier cannot read (not rgb8/bgr8, wrong shape) is logged and gets no score, so the success
node sees the score go stale and declares nothing. Images are taken best-effort (what a camera
driver offers), only the newest is kept: a slow classifier skips frames rather than falling behind.
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora_msgs_py import sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class SuccessClassifierNodeConfig:
    """Parameters of the ``success_classifier`` node."""

    model: str = ""  # path of the classifier file (flora success train --out)
    camera_topic: str = "/camera/camera/color/image_raw"
    out_topic: str = "/flora/classifier/success"
    report_period_s: float = 10.0  # how often the node logs what it has scored

    def __post_init__(self) -> None:
        if self.report_period_s <= 0:
            raise ValueError(f"report_period_s must be positive, got {self.report_period_s}")


class SuccessClassifierNode(Node):
    def __init__(self) -> None:
        super().__init__("success_classifier")
        from sensor_msgs.msg import Image
        from std_msgs.msg import Float32

        from flora.learning.success_classifier import SuccessClassifier

        self.cfg = declare_dataclass_parameters(self, SuccessClassifierNodeConfig)
        if not self.cfg.model:
            raise ValueError("parameter 'model' (a classifier from `flora success train`) is required")
        self.classifier = SuccessClassifier.load(self.cfg.model)
        self.float32 = Float32
        self.scored = self.above = self.unreadable = 0
        self.pub = self.create_publisher(Float32, self.cfg.out_topic,
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(Image, self.cfg.camera_topic, self.on_image,
                                 QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.create_timer(self.cfg.report_period_s, self.report)
        threshold = self.classifier.config.threshold
        self.get_logger().info(f"{self.cfg.model} (success at score ≥ {threshold:g}): {self.cfg.camera_topic} → "
                               f"{self.cfg.out_topic}")

    def on_image(self, msg) -> None:
        try:
            rgb = sensors.image_from_msg(msg)
            if rgb.ndim != 3:
                raise ValueError(f"expected a colour image, got encoding {msg.encoding!r}")
            score = self.classifier.score(rgb)
        except ValueError as exc:
            self.unreadable += 1
            self.get_logger().error(f"image not scored: {exc}", throttle_duration_sec=5.0)
            return
        self.scored += 1
        self.above += int(score >= self.classifier.config.threshold)
        self.pub.publish(self.float32(data=float(score)))

    def report(self) -> None:
        self.get_logger().info(f"scored {self.scored} images, {self.above} at or above the threshold, "
                               f"{self.unreadable} unreadable")


def main() -> int:
    return run_node(SuccessClassifierNode)


if __name__ == "__main__":
    raise SystemExit(main())
