"""``franka_bridge``: learner ``Action`` → safe driver command, with a watchdog that holds the arm.

Every action passes :class:`flora.robot.safety.SafetyFilter`: clipped to the workspace box and the
per-step limits around the measured pose, rate-limited; a malformed action (NaN, wrong length)
is rejected with a logged reason and the arm holds. When no valid action arrives for
``limits.watchdog_timeout_s`` (learner stalled or dead) the bridge commands the measured pose: the
arm holds. In ``lockstep`` the sim only advances on commands, so a silent learner already freezes
it; the watchdog then only reports the stall instead of pushing the sim a step.

Topic names are parameters (``driver.*``) so the same node drives franka_ros2's Cartesian
impedance controller on a real arm or ``sim_franka``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.safety import BridgeLimits, Command, Pose, SafetyFilter
from flora.robot.topics import GRIPPER_JOINT_NAME, GRIPPER_MAX_WIDTH_M, DriverTopics, FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class FrankaBridgeConfig:
    """Parameters of the ``franka_bridge`` node."""

    clock_mode: str = "lockstep"  # "lockstep" (sim advances per command) or "realtime" (a real arm)
    watchdog_period_s: float = 0.02  # how often the watchdog looks
    base_frame_id: str = "base"
    limits: BridgeLimits = field(default_factory=BridgeLimits)
    driver: DriverTopics = field(default_factory=DriverTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.clock_mode not in ("lockstep", "realtime"):
            raise ValueError(f"clock_mode must be 'lockstep' or 'realtime', got {self.clock_mode!r}")


class FrankaBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("franka_bridge")
        self.cfg = declare_dataclass_parameters(self, FrankaBridgeConfig)
        self.filter = SafetyFilter(self.cfg.limits)
        self.measured: Pose | None = None
        self.measured_stamp_ns = 0
        self.commands_sent = 0
        self.actions_clipped = 0
        self.actions_rejected = 0

        from flora_msgs.msg import Action
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState

        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_pose = self.create_publisher(PoseStamped, self.cfg.driver.equilibrium_pose, qos)
        self.pub_gripper = self.create_publisher(JointState, self.cfg.driver.gripper_command, qos)
        self.create_subscription(PoseStamped, self.cfg.driver.current_pose, self.on_pose, qos)
        self.create_subscription(Action, self.cfg.flora.action, self.on_action, qos)
        self.create_timer(self.cfg.watchdog_period_s, self.on_watchdog)
        self.get_logger().info(
            f"{self.cfg.flora.action} → {self.cfg.driver.equilibrium_pose} ({self.cfg.clock_mode}); workspace "
            f"{self.cfg.limits.workspace_low}–{self.cfg.limits.workspace_high} m, watchdog "
            f"{self.cfg.limits.watchdog_timeout_s * 1000:.0f} ms"
        )

    def on_pose(self, msg) -> None:
        position, quaternion = sensors.pose_from_msg(msg)
        try:
            self.measured = Pose.of(position, quaternion)
        except ValueError as exc:
            self.get_logger().error(f"driver reports an invalid pose ({exc}); not commanding until it is valid")
            self.measured = None
            return
        self.measured_stamp_ns = convert.stamp_ns_of(msg)

    def on_action(self, msg) -> None:
        if self.measured is None:
            self.get_logger().warning("action before any measured pose: not executed", throttle_duration_sec=2.0)
            return
        delta, gripper = convert.action_from_msg(msg)
        command = self.filter.act(delta, gripper, self.measured, now=time.monotonic(),
                                  rate_limited=self.cfg.clock_mode == "realtime")
        if command is None:
            return  # rate-limited
        if command.hold:
            self.actions_rejected += 1
            self.get_logger().warning(f"rejected action at step {msg.step}: {command.reason}; holding")
        elif command.clipped:
            self.actions_clipped += 1
            self.get_logger().info(f"step {msg.step}: clipped by {', '.join(command.clipped)}",
                                   throttle_duration_sec=1.0)
        self.send(command, convert.stamp_ns_of(msg))

    def on_watchdog(self) -> None:
        if self.measured is None:
            return
        command = self.filter.check_watchdog(self.measured, now=time.monotonic())
        if command is None:
            return
        if self.cfg.clock_mode == "lockstep":
            self.get_logger().warning(f"{command.reason}; the lockstep sim is frozen until actions resume")
            return
        self.get_logger().warning(f"{command.reason}; holding the measured pose")
        self.send(command, self.measured_stamp_ns)

    def send(self, command: Command, stamp_ns: int) -> None:
        # Gripper first: in lockstep the sim steps when the pose arrives with a matching gripper stamp.
        width = (1.0 - command.gripper) * GRIPPER_MAX_WIDTH_M
        self.pub_gripper.publish(convert.to_ros("sensor_msgs/msg/JointState", sensors.joint_state_fields(
            [GRIPPER_JOINT_NAME], [width], stamp_ns)))
        self.pub_pose.publish(convert.to_ros("geometry_msgs/msg/PoseStamped", sensors.pose_stamped_fields(
            command.target.position, command.target.quaternion, stamp_ns, self.cfg.base_frame_id)))
        self.commands_sent += 1


def main() -> int:
    return run_node(FrankaBridgeNode)


if __name__ == "__main__":
    raise SystemExit(main())
