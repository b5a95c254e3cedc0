"""``potential``: FlowState → PotentialState with a reward artifact's program, φ(o_t, o_0; θ).

The first FlowState of an episode (a new ``episode`` number, or ``step`` 0) is o_0. A frame on
which the program fails is published with ``valid = false``, the error, and the last valid
potential, so the reward stays defined and the failure is visible. Messages of an episode older
than the current one are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.topics import FloraTopics
from flora_msgs_py import convert
from flora_nodes.node_support import declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class PotentialNodeConfig:
    """Parameters of the ``potential`` node."""

    artifact: str = ""  # path of the reward artifact (YAML written by `flora learn`)
    flora: FloraTopics = field(default_factory=FloraTopics)


class PotentialNode(Node):
    def __init__(self) -> None:
        super().__init__("potential")
        from flora_msgs.msg import FlowState, PotentialState

        from flora.artifact import RewardArtifact
        from flora.reward import EpisodePotential

        self.cfg = declare_dataclass_parameters(self, PotentialNodeConfig)
        if not self.cfg.artifact:
            raise ValueError("parameter 'artifact' (path of the reward artifact) is required")
        self.artifact = RewardArtifact.load(self.cfg.artifact)
        self.potential = EpisodePotential(self.artifact)
        self.episode: int | None = None
        self.failures = 0
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(PotentialState, self.cfg.flora.potential, qos)
        self.create_subscription(FlowState, self.cfg.flora.flow, self.on_flow, qos)
        self.get_logger().info(f"program {self.artifact.program.name!r} from {self.cfg.artifact}: "
                               f"{self.cfg.flora.flow} → {self.cfg.flora.potential}")

    def on_flow(self, msg) -> None:
        if self.episode is not None and msg.episode < self.episode:
            return  # a straggler from an episode that is over
        try:
            flow = convert.motion_flow_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"malformed FlowState (episode {msg.episode}, step {msg.step}): {exc}")
            return
        if msg.episode != self.episode or msg.step == 0:
            self.episode = msg.episode
            value = self.potential.start(flow)
        else:
            value = self.potential(flow)
        if not value.valid:
            self.failures += 1
            self.get_logger().warning(f"episode {msg.episode} step {msg.step}: {value.error}",
                                      throttle_duration_sec=1.0)
        self.pub.publish(convert.to_ros("flora_msgs/msg/PotentialState", convert.potential_state_fields(
            value.potential, value.stage, convert.stamp_ns_of(msg), msg.episode, msg.step, value.valid, value.error)))


def main() -> int:
    return run_node(PotentialNode)


if __name__ == "__main__":
    raise SystemExit(main())
