"""``sim_franka``: the simulated Franka behind a real arm's driver interface, plus a RealSense-style camera.

Subscribes the equilibrium pose and the gripper joint command (what the bridge sends a real arm),
publishes colour (rgb8 or bgr8), depth (32FC1 metres or RealSense's 16UC1 millimetres) and
camera_info on the RealSense topic names, joint states, the measured end-effector pose, the
sparse success signal, and the privileged ground truth on ``/sim/ground_truth/state`` (for
benchmarks and tests only). Serves ``ResetEpisode``.

Clock modes: ``lockstep`` advances one control step per command (a pose and the gripper command
with the same stamp; the gripper may be missing for ``gripper_wait_s``), then renders and
publishes; ``realtime`` steps at ``rate_hz`` towards the latest target, holding when there is none.
Frame stamps are simulated time: 1 / control rate per step, increasing across episodes.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco: headless rendering

from dataclasses import dataclass, field

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.sim_driver import SimArmDriver, SimStep
from flora.robot.topics import GRIPPER_MAX_WIDTH_M, CameraTopics, DriverTopics, FloraTopics
from flora.sim.record import Topics, sim_frame_messages
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class SimFrankaConfig:
    """Parameters of the ``sim_franka`` node."""

    task: str = "box_open"
    variant: str = "default"
    seed: int = 0
    image_size: int = 224
    clock_mode: str = "lockstep"  # "lockstep" or "realtime"
    rate_hz: float = 10.0  # realtime: control steps (and camera frames) per wall-clock second
    gripper_wait_s: float = 0.05  # lockstep: wait this long for the gripper command matching a pose
    color_encoding: str = "rgb8"  # "rgb8", or "bgr8" as a RealSense driver may publish
    depth_encoding: str = "32FC1"  # "32FC1" metres, or "16UC1" millimetres as a RealSense driver publishes
    publish_success: bool = True  # false: no /flora/success from the sim (a `success` node is the source)
    camera: CameraTopics = field(default_factory=CameraTopics)
    driver: DriverTopics = field(default_factory=DriverTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.clock_mode not in ("lockstep", "realtime"):
            raise ValueError(f"clock_mode must be 'lockstep' or 'realtime', got {self.clock_mode!r}")
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if self.color_encoding not in ("rgb8", "bgr8"):
            raise ValueError(f"color_encoding must be 'rgb8' or 'bgr8', got {self.color_encoding!r}")
        if self.depth_encoding not in ("32FC1", "16UC1"):
            raise ValueError(f"depth_encoding must be '32FC1' or '16UC1', got {self.depth_encoding!r}")


class SimFrankaNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_franka")
        self.cfg = declare_dataclass_parameters(self, SimFrankaConfig)
        from flora.sim import make_env

        self.env = make_env(self.cfg.task, self.cfg.variant, image_size=self.cfg.image_size)
        self.driver = SimArmDriver(self.env)
        self.episode = 0
        self.step_ns = int(NS_PER_S / self.env.config.control_hz)
        self.clock_ns = 0
        self.episode_over = False
        self._pending_stamp: int | None = None
        self._gripper_stamp = -1
        self._pending_timer = None

        from flora_msgs.srv import ResetEpisode
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState

        self.qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        c, d, f = self.cfg.camera, self.cfg.driver, self.cfg.flora
        self.topics = Topics(camera=c, driver=d, flora=f)
        self._frame_publishers: dict[str, object] = {}  # created on first use, from the frame's own list
        self.create_subscription(PoseStamped, d.equilibrium_pose, self.on_target, self.qos)
        self.create_subscription(JointState, d.gripper_command, self.on_gripper, self.qos)
        self.create_service(ResetEpisode, f.reset_service, self.on_reset)
        if self.cfg.clock_mode == "realtime":
            self.create_timer(1.0 / self.cfg.rate_hz, self.advance)
        self.reset(self.cfg.seed, self.cfg.variant)
        self.get_logger().info(
            f"{self.cfg.task}/{self.cfg.variant} in {self.cfg.clock_mode} mode, {self.cfg.image_size} px; "
            f"commands on {d.equilibrium_pose}, frames on {c.color}"
        )

    # --- episodes -------------------------------------------------------------------------------
    def reset(self, seed: int, variant: str) -> SimStep:
        step = self.driver.reset(seed=seed, variant=variant or "default")
        self.episode += 1
        self.episode_over = False
        self._pending_stamp = None
        self.clock_ns += NS_PER_S  # a gap between episodes keeps stamps unique and increasing
        self.publish(step)
        return step

    def on_reset(self, request, response):
        if request.task and request.task != self.cfg.task:
            response.ok = False
            response.message = f"this sim runs {self.cfg.task!r}; start another node for {request.task!r}"
            return response
        try:
            self.reset(int(request.seed), request.variant)
        except ValueError as exc:  # unknown variant: say so, keep the current episode
            response.ok, response.message = False, str(exc)
            return response
        response.ok, response.episode = True, self.episode
        stamp = convert.stamp_fields(self.clock_ns)  # the frame reset() just published
        response.first_frame_stamp.sec, response.first_frame_stamp.nanosec = stamp["sec"], stamp["nanosec"]
        response.message = f"episode {self.episode}: {self.cfg.task}/{request.variant or 'default'} seed {request.seed}"
        self.get_logger().info(response.message)
        return response

    # --- commands -------------------------------------------------------------------------------
    def on_target(self, msg) -> None:
        position, quaternion = sensors.pose_from_msg(msg)
        try:
            self.driver.set_target(position, quaternion)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring target: {exc}; holding")
            return
        if self.cfg.clock_mode != "lockstep":
            return
        self._pending_stamp = convert.stamp_ns_of(msg)
        if self._gripper_stamp >= self._pending_stamp:
            self.advance()
        elif self._pending_timer is None:
            self._pending_timer = self.create_timer(self.cfg.gripper_wait_s, self._gripper_timeout)

    def on_gripper(self, msg) -> None:
        if len(msg.position) != 1 or not np.isfinite(msg.position[0]):
            self.get_logger().warning(f"ignoring gripper command {list(msg.position)}: expected one finite width")
            return
        self.driver.set_gripper(1.0 - float(msg.position[0]) / GRIPPER_MAX_WIDTH_M)
        self._gripper_stamp = convert.stamp_ns_of(msg)
        if self.cfg.clock_mode == "lockstep" and self._pending_stamp is not None \
                and self._gripper_stamp >= self._pending_stamp:
            self.advance()

    def _gripper_timeout(self) -> None:
        if self._pending_stamp is not None:
            self.advance()  # the pose alone: the gripper keeps its last command

    def advance(self) -> None:
        if self._pending_timer is not None:
            self._pending_timer.cancel()
            self.destroy_timer(self._pending_timer)
            self._pending_timer = None
        self._pending_stamp = None
        if self.episode_over and self.cfg.clock_mode == "lockstep":
            return  # the episode ended: hold until the next reset
        # In realtime the arm and camera run on, like hardware: episodes are the learner's business.
        step = self.driver.step()
        self.episode_over = step.terminated or step.truncated
        self.publish(step)

    # --- output ---------------------------------------------------------------------------------
    def publish(self, step: SimStep) -> None:
        """Publish one frame: the same messages `flora sim record` writes to bags."""
        self.clock_ns += self.step_ns
        frame = sim_frame_messages(step.obs, step.info, self.env, self.clock_ns, self.episode, step.step, self.topics)
        for topic, type_name, fields in frame:
            if topic == self.cfg.flora.success and not self.cfg.publish_success:
                continue  # standing in for hardware: success comes from the success node
            fields = self._encoded(topic, fields, step.obs)
            publisher = self._frame_publishers.get(topic)
            if publisher is None:
                publisher = self.create_publisher(convert.ros_message_class(type_name), topic, self.qos)
                self._frame_publishers[topic] = publisher
            publisher.publish(convert.to_ros(type_name, fields))

    def _encoded(self, topic: str, fields: dict, obs: dict) -> dict:
        """Colour and depth in the configured encodings (a RealSense driver's bgr8 / 16UC1 millimetres)."""
        if topic == self.cfg.camera.color and self.cfg.color_encoding == "bgr8":
            return {**fields, "encoding": "bgr8", "data": np.ascontiguousarray(obs["rgb"][..., ::-1]).tobytes()}
        if topic == self.cfg.camera.depth and self.cfg.depth_encoding == "16UC1":
            return sensors.depth_image_fields(obs["depth"], self.clock_ns, fields["header"]["frame_id"], "16UC1")
        return fields

    def close(self) -> None:
        self.env.close()


def main() -> int:
    return run_node(SimFrankaNode)


if __name__ == "__main__":
    raise SystemExit(main())
