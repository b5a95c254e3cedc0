"""``franka_bridge``: learner ``Action`` → safe driver command; watchdog, e-stop latch and go-home.

Every action passes :class:`flora.robot.safety.SafetyFilter`: clipped to the workspace box (its
floor raised to the table plus clearance), the per-step limits around the measured pose and the
speed bound, rate-limited; a malformed action (NaN, wrong length) is rejected with a logged reason
and the arm holds. When no valid action arrives for ``limits.watchdog_timeout_s`` (learner stalled
or dead) the bridge commands the measured pose: the arm holds. In ``lockstep`` the sim only
advances on commands, so a silent learner already freezes it; the watchdog then only reports.

Profiles (:mod:`flora.robot.profile`): ``sim`` talks to ``sim_franka`` (gripper as a JointState
opening command); ``franka_ros2`` to a real arm (equilibrium pose of the Cartesian impedance
controller, feedback from the state broadcaster's current pose and ``/joint_states``, the hand
through franka_gripper's Move/Grasp/Homing actions — ``franka_msgs`` is imported only then).

E-stop (:mod:`flora.robot.supervisor`): ``std_msgs/Bool`` on ``/flora/estop``, true latches a hold
of the measured pose; actions and homing are refused until ``std_srvs/Trigger``
``/flora/estop/clear`` is called while the topic's last value is false. ``/flora/bridge/go_home``
(Trigger) moves to the home pose through the same filter and answers once within tolerance, or
fails after the timeout. The bridge's state is JSON on ``/flora/bridge/status`` (latched).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from flora.robot.profile import (
    FRANKA_MSGS_MISSING,
    FrankaGripperConfig,
    GripperLatch,
    ProfileError,
    check_clock,
    resolve_gripper,
)
from flora.robot.safety import BridgeLimits, Command, Pose, SafetyFilter
from flora.robot.supervisor import EstopLatch, HomeConfig, Homing, home_delta
from flora.robot.topics import GRIPPER_JOINT_NAME, GRIPPER_MAX_WIDTH_M, DriverTopics, FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class FrankaBridgeConfig:
    """Parameters of the ``franka_bridge`` node."""

    profile: str = "sim"  # "sim" (sim_franka) or "franka_ros2" (a real arm through franka_ros2)
    gripper: str = ""  # "joint_command", "franka_action", "none"; empty: the profile's default
    clock_mode: str = "lockstep"  # "lockstep" (sim advances per command) or "realtime" (a real arm)
    watchdog_period_s: float = 0.02  # how often the watchdog looks
    status_period_s: float = 1.0  # the status is republished this often (and on every change)
    base_frame_id: str = "base"  # frame of the equilibrium pose (franka_ros2: fr3_link0 or base)
    limits: BridgeLimits = field(default_factory=BridgeLimits)
    home: HomeConfig = field(default_factory=HomeConfig)
    franka_gripper: FrankaGripperConfig = field(default_factory=FrankaGripperConfig)
    driver: DriverTopics = field(default_factory=DriverTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.clock_mode not in ("lockstep", "realtime"):
            raise ValueError(f"clock_mode must be 'lockstep' or 'realtime', got {self.clock_mode!r}")
        resolve_gripper(self.profile, self.gripper)
        check_clock(self.profile, self.clock_mode)
        low, high = self.limits.low, self.limits.workspace_high
        if not all(lo <= p <= hi for lo, p, hi in zip(low, self.home.position, high, strict=True)):
            raise ValueError(f"home.position {tuple(self.home.position)} lies outside the workspace box "
                             f"{tuple(low)}–{tuple(high)} (floor raised to the table plus clearance)")


class FrankaBridgeNode(Node):
    def __init__(self) -> None:
        super().__init__("franka_bridge")
        self.cfg = declare_dataclass_parameters(self, FrankaBridgeConfig)
        self.gripper_mode = resolve_gripper(self.cfg.profile, self.cfg.gripper)
        self.realtime = self.cfg.clock_mode == "realtime"
        self.filter = SafetyFilter(self.cfg.limits)
        self.estop = EstopLatch()
        self.lock = threading.RLock()  # the go_home service runs in its own thread (see _start_go_home_service)
        self.measured: Pose | None = None
        self.measured_stamp_ns = 0
        self.measured_count = 0
        self.joint_states_at: float | None = None
        self.homing: Homing | None = None
        self.commands_sent = 0
        self.actions_clipped = 0
        self.actions_rejected = 0
        self.actions_blocked = 0  # arrived while e-stopped or homing
        self.last_hold_reason = ""
        self._last_status = ""

        from flora_msgs.msg import Action
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, String
        from std_srvs.srv import Trigger

        d, f = self.cfg.driver, self.cfg.flora
        self.gripper_client = self._make_gripper_client() if self.gripper_mode == "franka_action" else None
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # A real driver's broadcasters may publish best-effort; a best-effort reader takes either kind.
        feedback_qos = qos if self.cfg.profile == "sim" else QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.pub_pose = self.create_publisher(PoseStamped, d.equilibrium_pose, qos)
        self.pub_gripper = (self.create_publisher(JointState, d.gripper_command, qos)
                            if self.gripper_mode == "joint_command" else None)
        self.pub_status = self.create_publisher(String, f.bridge_status, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.create_subscription(PoseStamped, d.current_pose, self.on_pose, feedback_qos)
        if self.cfg.profile == "franka_ros2":
            self.create_subscription(JointState, d.joint_states, self.on_joint_states, feedback_qos)
        self.create_subscription(Action, f.action, self.on_action, qos)
        self.create_subscription(Bool, f.estop, self.on_estop, qos)
        self.create_service(Trigger, f.estop_clear, self.on_estop_clear)
        self.create_timer(self.cfg.watchdog_period_s, self.on_watchdog)
        self.create_timer(self.cfg.status_period_s, lambda: self.publish_status(force=True))
        self.publish_status(force=True)
        self._start_go_home_service(Trigger, f.go_home)
        self.get_logger().info(
            f"profile {self.cfg.profile}, gripper {self.gripper_mode}: {f.action} → {d.equilibrium_pose} "
            f"({self.cfg.clock_mode}); workspace {tuple(self.cfg.limits.low)}–{self.cfg.limits.workspace_high} m, "
            f"watchdog {self.cfg.limits.watchdog_timeout_s * 1000:.0f} ms; e-stop on {f.estop}"
        )

    # --- the real hand (franka_ros2 profile) ---------------------------------------------------
    def _make_gripper_client(self):
        try:
            from franka_msgs.action import Grasp, Homing, Move
        except ImportError as exc:
            raise ProfileError(f"{FRANKA_MSGS_MISSING} ({exc})") from None
        from rclpy.action import ActionClient

        g = self.cfg.franka_gripper
        client = {
            "types": {"move": Move, "grasp": Grasp, "homing": Homing},
            "move": ActionClient(self, Move, g.action_name("move")),
            "grasp": ActionClient(self, Grasp, g.action_name("grasp")),
            "homing": ActionClient(self, Homing, g.action_name("homing")),
        }
        self.gripper_latch = GripperLatch(g.close_above, g.open_below)
        if g.homing_on_start:
            if client["homing"].wait_for_server(timeout_sec=10.0):
                client["homing"].send_goal_async(Homing.Goal())
            else:
                self.get_logger().error(f"no gripper action server at {g.action_name('homing')}: homing skipped")
        return client

    def _send_gripper_goal(self, gripper: float) -> None:
        goal_kind = self.gripper_latch.update(gripper)
        if goal_kind is None:
            return
        g, client = self.cfg.franka_gripper, self.gripper_client
        if not client[goal_kind].server_is_ready():
            self.gripper_latch.state = None  # try again with the next command
            self.get_logger().warning(f"gripper action server {g.action_name(goal_kind)} is not available",
                                      throttle_duration_sec=2.0)
            return
        goal = client["types"][goal_kind].Goal()
        goal.speed = g.speed
        if goal_kind == "grasp":
            goal.width, goal.force = g.grasp_width, g.force
            goal.epsilon.inner, goal.epsilon.outer = g.epsilon_inner, g.epsilon_outer
        else:
            goal.width = g.open_width
        client[goal_kind].send_goal_async(goal)

    # --- feedback --------------------------------------------------------------------------------
    def on_pose(self, msg) -> None:
        position, quaternion = sensors.pose_from_msg(msg)
        with self.lock:
            try:
                self.measured = Pose.of(position, quaternion)
            except ValueError as exc:
                self.get_logger().error(f"driver reports an invalid pose ({exc}); not commanding until it is valid")
                self.measured = None
                return
            self.measured_stamp_ns = convert.stamp_ns_of(msg)
            self.measured_count += 1

    def on_joint_states(self, msg) -> None:
        self.joint_states_at = time.monotonic()

    # --- actions and the watchdog ----------------------------------------------------------------
    def on_action(self, msg) -> None:
        with self.lock:
            if self.estop.latched or self.homing is not None:
                self.actions_blocked += 1
                why = "e-stop latched" if self.estop.latched else "going home"
                self.get_logger().warning(f"action at step {msg.step} not executed: {why}", throttle_duration_sec=2.0)
                return
            if self.measured is None:
                self.get_logger().warning("action before any measured pose: not executed", throttle_duration_sec=2.0)
                return
            delta, gripper = convert.action_from_msg(msg)
            was_holding = self.filter.holding
            command = self.filter.act(delta, gripper, self.measured, now=time.monotonic(), rate_limited=self.realtime)
            if command is None:
                return  # rate-limited
            if command.hold:
                self.actions_rejected += 1
                self.last_hold_reason = command.reason
                self.get_logger().warning(f"rejected action at step {msg.step}: {command.reason}; holding")
            elif command.clipped:
                self.actions_clipped += 1
                self.get_logger().info(f"step {msg.step}: clipped by {', '.join(command.clipped)}",
                                       throttle_duration_sec=1.0)
            self.send(command, convert.stamp_ns_of(msg))
            if was_holding != self.filter.holding:
                self.publish_status()

    def on_watchdog(self) -> None:
        with self.lock:
            if self.measured is None or self.estop.latched or self.homing is not None:
                return
            command = self.filter.check_watchdog(self.measured, now=time.monotonic(), anchor=self.realtime)
            if command is None:
                return
            self.last_hold_reason = command.reason
            if not self.realtime:
                self.get_logger().warning(f"{command.reason}; the lockstep sim is frozen until actions resume")
            else:
                self.get_logger().warning(f"{command.reason}; holding the measured pose")
                self.send(command, self.measured_stamp_ns)
            self.publish_status()

    def send(self, command: Command, stamp_ns: int) -> None:
        # Gripper first: in lockstep the sim steps when the pose arrives with a matching gripper stamp.
        if self.pub_gripper is not None:
            width = (1.0 - command.gripper) * GRIPPER_MAX_WIDTH_M
            self.pub_gripper.publish(convert.to_ros("sensor_msgs/msg/JointState", sensors.joint_state_fields(
                [GRIPPER_JOINT_NAME], [width], stamp_ns)))
        elif self.gripper_client is not None:
            self._send_gripper_goal(command.gripper)
        self.pub_pose.publish(convert.to_ros("geometry_msgs/msg/PoseStamped", sensors.pose_stamped_fields(
            command.target.position, command.target.quaternion, stamp_ns, self.cfg.base_frame_id)))
        self.commands_sent += 1

    # --- e-stop ----------------------------------------------------------------------------------
    def on_estop(self, msg) -> None:
        with self.lock:
            if not self.estop.signal(bool(msg.data)):
                self.publish_status()
                return
            self.last_hold_reason = "e-stop asserted"
            self.get_logger().error(f"E-STOP asserted on {self.cfg.flora.estop}: holding; release it and call "
                                    f"{self.cfg.flora.estop_clear} to resume")
            if self.measured is not None:
                command = self.filter.hold(self.measured, "e-stop")
                if self.realtime:
                    self.send(command, self.measured_stamp_ns)
            self.publish_status()

    def on_estop_clear(self, request, response):
        with self.lock:
            response.success, response.message = self.estop.clear()
            self.get_logger().info(f"e-stop clear requested: {response.message}")
            self.publish_status()
        return response

    # --- going home ------------------------------------------------------------------------------
    def _start_go_home_service(self, srv_type, name: str) -> None:
        """Serve go_home on a node of its own, spun by its own executor thread.

        The service blocks until the arm is home, while the pose feedback keeps arriving. In one
        MultiThreadedExecutor that blocking call starved it: with a worker held by go_home, a callback
        queued behind the busy other worker is re-yielded and re-submitted by the executor in a loop
        (rclpy re-polls tasks that have not started), which spun at 100 % CPU and left the feedback
        callbacks seconds late — homing stalled short of home. Separate executors never share a queue.
        """
        # No global arguments: the launcher's ``__node`` remap would give it the bridge's name too; the
        # service's name comes from the parameters (flora.go_home).
        self._go_home_node = rclpy.create_node(f"{self.get_name()}_go_home", context=self.context,
                                               use_global_arguments=False, start_parameter_services=False)
        self._go_home_node.create_service(srv_type, name, self.on_go_home)
        self._go_home_executor = SingleThreadedExecutor(context=self.context)
        self._go_home_executor.add_node(self._go_home_node)
        threading.Thread(target=self._go_home_executor.spin, name="go_home", daemon=True).start()

    def close(self) -> None:
        self._go_home_executor.shutdown(timeout_sec=1.0)
        self._go_home_node.destroy_node()

    def on_go_home(self, request, response):
        with self.lock:
            problem = ("e-stop latched" if self.estop.latched else "no measured pose from the driver yet"
                       if self.measured is None else "already going home" if self.homing is not None else "")
            if problem:
                response.success, response.message = False, f"go_home refused: {problem}"
                return response
            self.homing = Homing(self.cfg.home)
            self.publish_status()
        self.get_logger().info(f"going home to {self.cfg.home.position}")
        try:
            response.success, response.message = self._home()
        finally:
            with self.lock:
                self.homing = None
                self.publish_status()
        self.get_logger().info(f"go_home: {response.message}")
        return response

    def _home(self) -> tuple[bool, str]:
        period = 1.0 / self.cfg.limits.max_command_rate_hz
        while True:
            with self.lock:
                homing, measured = self.homing, self.measured
                if self.estop.latched:
                    return False, "e-stop asserted while going home; holding"
                if measured is None:
                    return False, "the driver's pose became invalid while going home"
                if homing.reached(measured):
                    # Stay at the pose judged at home until the learner acts again. Sent, because the
                    # targets still in flight were computed from older poses and can lie farther away.
                    command = self.filter.hold(measured, "at home")
                    if self.realtime:
                        self.send(command, self.measured_stamp_ns)
                    return True, f"at home ({homing.describe(measured)})"
                if homing.timed_out():
                    command = self.filter.hold(measured, "go_home timed out")
                    if self.realtime:
                        self.send(command, self.measured_stamp_ns)
                    return False, f"go_home timed out after {self.cfg.home.timeout_s} s, {homing.describe(measured)}"
                command = self.filter.act(home_delta(measured, self.cfg.home), self.cfg.home.gripper, measured,
                                          now=time.monotonic(), rate_limited=self.realtime)
                if command is not None:
                    self.send(command, self.measured_stamp_ns)
                seen = self.measured_count
            if self.realtime:
                time.sleep(period)
            else:  # lockstep: the sim steps once per command; wait for the frame it causes
                deadline = time.monotonic() + 1.0
                while self.measured_count == seen and time.monotonic() < deadline:
                    time.sleep(0.002)

    # --- status ----------------------------------------------------------------------------------
    def state(self) -> str:
        if self.estop.latched:
            return "estop"
        if self.homing is not None:
            return "homing"
        if self.measured is None:
            return "waiting_for_driver"
        return "holding" if self.filter.holding else "running"

    def publish_status(self, force: bool = False) -> None:
        with self.lock:
            status = {
                "state": self.state(), "profile": self.cfg.profile, "gripper": self.gripper_mode,
                "clock_mode": self.cfg.clock_mode, "estop_asserted": self.estop.asserted,
                "estop_latched": self.estop.latched, "hold_reason": self.last_hold_reason if self.filter.holding
                else "", "commands_sent": self.commands_sent, "actions_clipped": self.actions_clipped,
                "actions_rejected": self.actions_rejected, "actions_blocked": self.actions_blocked,
            }
            if self.cfg.profile == "franka_ros2":
                status["joint_states_age_s"] = (None if self.joint_states_at is None
                                                else round(time.monotonic() - self.joint_states_at, 3))
            key = json.dumps({k: status[k] for k in ("state", "estop_asserted", "estop_latched", "hold_reason")})
            if not force and key == self._last_status:
                return
            self._last_status = key
            from std_msgs.msg import String

            self.pub_status.publish(String(data=json.dumps(status)))


def main() -> int:
    return run_node(FrankaBridgeNode)


if __name__ == "__main__":
    raise SystemExit(main())
