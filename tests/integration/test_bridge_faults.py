"""franka_bridge under faults, as real processes over DDS: e-stop, killed learner, go-home, the franka_ros2 profile.

The test process plays the learner (and, for the franka_ros2 profile, the arm's driver); the arm is
``sim_franka`` in realtime mode, which runs on like hardware whether or not commands come.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flora.robot.safety import BridgeLimits
from flora.robot.supervisor import HomeConfig
from flora_msgs_py import convert, sensors
from tests.integration.ros_harness import TestParticipant, launch, node_log
from tests.integration.test_sim_bridge import ACTION_STREAMER

pytestmark = pytest.mark.slow
LIMITS = BridgeLimits()
EQUILIBRIUM = "/cartesian_impedance_controller/equilibrium_pose"
CURRENT_POSE = "/franka_robot_state_broadcaster/current_pose"


def sim_graph(**bridge: object) -> list[dict]:
    return [
        {"name": "sim_franka", "module": "flora_nodes.sim_franka",
         "parameters": {"task": "box_open", "clock_mode": "realtime", "rate_hz": 20.0, "image_size": 64}},
        {"name": "franka_bridge", "module": "flora_nodes.franka_bridge",
         "parameters": {"clock_mode": "realtime", **bridge}},
    ]


class Arm:
    """The learner's side: actions out (streamed from a timer while we spin), targets, poses and status in."""

    def __init__(self, participant: TestParticipant) -> None:
        from flora_msgs.msg import Action
        from geometry_msgs.msg import PoseStamped
        from std_msgs.msg import Bool, String

        self.p = participant
        self.targets = participant.record(PoseStamped, EQUILIBRIUM)
        self.poses = participant.record(PoseStamped, CURRENT_POSE)
        self.status = participant.record(String, "/flora/bridge/status")
        self.actions = participant.publisher(Action, "/flora/action")
        self.estop = participant.publisher(Bool, "/flora/estop")
        self.step = 0
        self._timer = None

    def wait_ready(self) -> None:
        self.p.spin_until(lambda: len(self.poses) > 3 and self.actions.get_subscription_count() >= 1
                          and self.estop.get_subscription_count() >= 1 and bool(self.status),
                          60, "sim and bridge to come up")

    def stream(self, delta_of_step, rate_hz: float = 20.0) -> None:
        def publish() -> None:
            self.step += 1
            self.actions.publish(convert.to_ros("flora_msgs/msg/Action", convert.action_fields(
                delta_of_step(self.step), 0.0, 0, 1, self.step)))
        self._timer = self.p.node.create_timer(1.0 / rate_hz, publish)

    def stop_stream(self) -> None:
        if self._timer is not None:
            self.p.node.destroy_timer(self._timer)
            self._timer = None

    def state(self) -> dict:
        return json.loads(self.status[-1].data) if self.status else {}

    def position(self) -> np.ndarray:
        return sensors.pose_from_msg(self.poses[-1])[0]

    def target_positions(self, start: int = 0) -> np.ndarray:
        return np.array([sensors.pose_from_msg(m)[0] for m in self.targets[start:]]).reshape(-1, 3)


def _changing(arm: Arm, since: int) -> bool:
    ys = arm.target_positions(since)[:, 1]
    return len(ys) >= 6 and len(np.unique(np.round(ys, 6))) >= 4


def _wiggle(step: int) -> list[float]:
    return [0.0, 0.01 if (step // 10) % 2 == 0 else -0.01, 0.0]


def test_estop_holds_until_cleared_while_released(tmp_path: Path, ros_env: dict, participant) -> None:
    from std_msgs.msg import Bool
    from std_srvs.srv import Trigger

    launcher = participant.watch(launch(sim_graph(), tmp_path / "logs", ros_env))
    try:
        arm = Arm(participant)
        arm.wait_ready()
        arm.stream(_wiggle)
        participant.spin_until(lambda: _changing(arm, 0), 30, "the targets to follow the actions")

        arm.estop.publish(Bool(data=True))
        participant.spin_until(lambda: arm.state().get("state") == "estop", 10, "the bridge to latch the e-stop")
        participant.spin_for(0.3)  # targets already on the wire when it latched
        latched_at = len(arm.targets)
        refused = participant.call(Trigger, "/flora/estop/clear", Trigger.Request())
        assert not refused.success and "still asserted" in refused.message
        home = participant.call(Trigger, "/flora/bridge/go_home", Trigger.Request())
        assert not home.success and "e-stop" in home.message
        participant.spin_for(1.0)  # actions keep streaming all along
        arm.estop.publish(Bool(data=False))  # released: still latched until cleared
        participant.spin_until(lambda: arm.state().get("estop_asserted") is False, 10, "the release")
        settled = arm.position()
        participant.spin_for(0.7)
        held = arm.target_positions(latched_at)
        assert len(held) == 0 or np.allclose(held, held[0], atol=1e-9), "the target changed while e-stopped"
        assert np.linalg.norm(arm.position() - settled) < 0.003, "the arm moved while e-stopped"
        # The status comes on a change and periodically, and a loaded machine streams slower: wait for the count.
        participant.spin_until(lambda: arm.state()["actions_blocked"] > 20, 10,
                               lambda: f"more than 20 actions blocked (status: {arm.state()})")
        assert arm.state()["state"] == "estop"

        cleared = participant.call(Trigger, "/flora/estop/clear", Trigger.Request())
        assert cleared.success, cleared.message
        resumed_at = len(arm.targets)
        participant.spin_until(lambda: _changing(arm, resumed_at), 30, "motion to resume after the clear")
        assert "E-STOP asserted" in node_log(launcher, "franka_bridge")
    finally:
        arm.stop_stream()
        launcher.stop()


def test_killed_learner_holds_within_the_watchdog_bound(tmp_path: Path, ros_env: dict, participant) -> None:
    launcher = participant.watch(launch(sim_graph(), tmp_path / "logs", ros_env))
    streamer = None
    try:
        arm = Arm(participant)
        arm.wait_ready()
        streamer = subprocess.Popen([sys.executable, "-c", ACTION_STREAMER, ros_env["ROS_DOMAIN_ID"]], env=ros_env)
        participant.spin_until(lambda: len(arm.targets) > 10 and arm.state().get("state") == "running", 60,
                               "the streamer driving the arm")
        streamer.send_signal(signal.SIGKILL)
        streamer.wait(timeout=10)
        participant.spin_until(lambda: "watchdog" in arm.state().get("hold_reason", ""), 10, "the watchdog hold")
        hold_at = len(arm.targets)
        silence = float(re.search(r"for ([0-9.]+) s", arm.state()["hold_reason"]).group(1))
        # The bridge's own clock: it never holds early, and holds within the timeout plus its 20 ms timer
        # period and some scheduling slack on a loaded machine. The reason rounds to the millisecond, so a hold
        # 0.3 ms after the timeout reads as exactly the timeout.
        print(f"watchdog hold after {silence:.3f} s of silence (timeout {LIMITS.watchdog_timeout_s} s)")
        assert LIMITS.watchdog_timeout_s <= silence <= LIMITS.watchdog_timeout_s + 0.2, silence
        participant.spin_for(1.0)
        after = arm.target_positions(hold_at - 1)  # the hold target and anything after it
        assert np.allclose(after, after[0], atol=1e-9), "targets kept changing after the hold"
        assert np.linalg.norm(arm.position() - after[0]) < 0.01  # the hold is where the arm is
    finally:
        if streamer is not None and streamer.poll() is None:
            streamer.kill()
        launcher.stop()


def test_go_home_returns_through_the_safety_filter(tmp_path: Path, ros_env: dict, participant) -> None:
    from std_srvs.srv import Trigger

    home = HomeConfig()
    launcher = participant.watch(launch(sim_graph(), tmp_path / "logs", ros_env))
    try:
        arm = Arm(participant)
        arm.wait_ready()
        arm.stream(lambda step: [0.0, 0.02, -0.01])
        participant.spin_until(lambda: np.linalg.norm(arm.position() - home.position) > 0.05, 30,
                               "the arm to move away from home")
        arm.stop_stream()
        before = len(arm.targets)
        reply = participant.call(Trigger, "/flora/bridge/go_home", Trigger.Request(), timeout_s=60)
        assert reply.success, reply.message
        participant.spin_for(0.2)
        assert np.linalg.norm(arm.position() - home.position) < home.tolerance_m + 0.005
        path = arm.target_positions(before)
        assert len(path) >= 3  # several rate-limited steps, not one jump
        assert np.all(np.abs(np.diff(path, axis=0)) <= 2 * LIMITS.max_step_translation + 1e-9)
        assert "at home" in reply.message and arm.state()["state"] in ("holding", "running")
    finally:
        arm.stop_stream()
        launcher.stop()


def test_franka_ros2_profile_against_a_driver_peer(tmp_path: Path, ros_env: dict, participant) -> None:
    """The test plays franka_ros2: state broadcaster pose + /joint_states out, equilibrium pose in."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    node = participant.node
    pose_pub = node.create_publisher(PoseStamped, CURRENT_POSE, 10)
    joints_pub = node.create_publisher(JointState, "/joint_states", 10)
    driver = {"position": np.array([0.45, 0.0, 0.25]), "quaternion": np.array(HomeConfig().quaternion)}

    def broadcast() -> None:
        stamp = time.time_ns()
        pose_pub.publish(convert.to_ros("geometry_msgs/msg/PoseStamped", sensors.pose_stamped_fields(
            driver["position"], driver["quaternion"], stamp, "base")))
        joints_pub.publish(convert.to_ros("sensor_msgs/msg/JointState", sensors.joint_state_fields(
            [f"fr3_joint{i}" for i in range(1, 8)], [0.0] * 7, stamp)))

    visited = [driver["position"].copy()]  # every position the driver peer has been at

    def follow(msg) -> None:  # an ideal impedance controller: the arm reaches each equilibrium pose
        if not driver.get("stuck"):
            driver["position"], driver["quaternion"] = sensors.pose_from_msg(msg)
            visited.append(driver["position"].copy())

    node.create_timer(0.02, broadcast)
    node.create_subscription(PoseStamped, EQUILIBRIUM, follow, 10)
    # A watchdog hold between our paced actions would command a measured pose that lags the peer.
    bridge = {"name": "franka_bridge", "module": "flora_nodes.franka_bridge",
              "parameters": {"profile": "franka_ros2", "gripper": "none", "clock_mode": "realtime",
                             "home.timeout_s": 2.0, "limits.watchdog_timeout_s": 5.0}}
    launcher = participant.watch(launch([bridge], tmp_path / "logs", ros_env))
    try:
        arm = Arm(participant)
        participant.spin_until(lambda: arm.actions.get_subscription_count() >= 1 and pose_pub.get_subscription_count()
                               >= 1 and joints_pub.get_subscription_count() >= 1 and bool(arm.status), 60,
                               "the bridge to subscribe the driver topics")
        participant.spin_for(0.3)

        def action_targets() -> list:  # a target answering an action carries the action's stamp (0 here)
            return [t for t in arm.targets if convert.stamp_ns_of(t) == 0]

        start = driver["position"].copy()
        for step in range(1, 6):
            answered = len(action_targets())
            arm.actions.publish(convert.to_ros("flora_msgs/msg/Action", convert.action_fields(
                [0.01, 0.0, 0.0], 1.0, 0, 1, step)))
            participant.spin_until(lambda n=answered: len(action_targets()) > n, 10, f"a target for action {step}")
            target = sensors.pose_from_msg(action_targets()[-1])[0]
            participant.spin_until(lambda t=target: np.allclose(driver["position"], t), 10,
                                   f"the driver to follow action {step}")
            participant.spin_for(0.15)  # its new pose reaches the bridge (usually; it may step from an older one)
        # Each target is 1 cm ahead of a pose the driver reported: the bridge steps from its feedback.
        targets = [sensors.pose_from_msg(t)[0] for t in action_targets()]
        assert len(targets) == 5
        step_x = np.array([0.01, 0.0, 0.0])
        for target in targets:
            assert any(np.allclose(target, p + step_x, atol=1e-9) for p in visited), (target, visited)
        moved = driver["position"] - start
        assert 0.01 - 1e-9 < moved[0] < 0.0501 and abs(moved[1]) < 1e-9 and abs(moved[2]) < 1e-9, moved
        assert all(m.header.frame_id == "base" for m in arm.targets)
        assert node.count_publishers("/flora/gripper/joint_command") == 0  # gripper: none sends nothing
        participant.spin_until(lambda: arm.state().get("joint_states_age_s") is not None, 10, "a status")
        status = arm.state()
        assert status["profile"] == "franka_ros2" and status["gripper"] == "none"

        # go_home against an arm that does not follow fails after home.timeout_s; against one that does, succeeds.
        from std_srvs.srv import Trigger

        driver["stuck"] = True
        reply = participant.call(Trigger, "/flora/bridge/go_home", Trigger.Request(), timeout_s=30)
        assert not reply.success and "timed out after 2.0 s" in reply.message, reply.message
        # The stuck arm ignores that attempt's targets; any still queued here are followed after un-sticking,
        # before the second attempt's (one publisher: delivered in order).
        participant.spin_for(0.5)
        driver["stuck"] = False
        reply = participant.call(Trigger, "/flora/bridge/go_home", Trigger.Request(), timeout_s=30)
        assert reply.success, reply.message
        # The bridge's last target holds the pose it judged at home; the driver may still have it queued.
        def last_targets() -> list:
            return [np.round(sensors.pose_from_msg(t)[0], 4).tolist() for t in arm.targets[-3:]]

        participant.spin_until(lambda: np.allclose(driver["position"], sensors.pose_from_msg(arm.targets[-1])[0]), 5,
                               lambda: f"the driver at the last target (at {np.round(driver['position'], 4).tolist()}"
                                       f", last targets {last_targets()})")
        assert np.linalg.norm(driver["position"] - HomeConfig().position) <= HomeConfig().tolerance_m
        assert launcher.poll() is None
    finally:
        launcher.stop()

    # Asking for the real hand without franka_msgs (a pip-only install) fails at startup, saying what to do.
    bridge["parameters"] = {"profile": "franka_ros2", "clock_mode": "realtime"}  # gripper: franka_action
    failing = launch([bridge], tmp_path / "no_hand", ros_env)
    try:
        failure = failing.wait(timeout_s=60)
        assert failure is not None and "install franka_ros2" in failure and "gripper: none" in failure, failure
    finally:
        failing.stop()


def test_operator_commands_drive_the_estop_and_homing(tmp_path: Path, ros_env: dict, participant) -> None:
    """`flora operator` from another process, as a person at a pip-only robot PC would use it."""
    launcher = participant.watch(launch(sim_graph()[1:], tmp_path / "logs", ros_env))  # the bridge, no arm

    def operator(action: str) -> tuple[int, str]:
        run = subprocess.run([sys.executable, "-m", "flora.cli", "operator", action, "--timeout", "20"],
                             env=ros_env, capture_output=True, text=True, timeout=120)
        return run.returncode, run.stdout + run.stderr

    try:
        arm = Arm(participant)
        participant.spin_until(lambda: bool(arm.status), 60, "the bridge's status")
        assert arm.state()["state"] == "waiting_for_driver"
        code, out = operator("home")
        assert code == 1 and "no measured pose" in out
        assert operator("estop")[0] == 0
        participant.spin_until(lambda: arm.state().get("estop_latched") is True, 10, "the latch")
        code, out = operator("clear")
        assert code == 1 and "still asserted" in out
        assert operator("release")[0] == 0
        code, out = operator("clear")
        assert code == 0 and "cleared" in out, out
        code, out = operator("status")
        assert code == 0 and json.loads(out)["estop_latched"] is False
    finally:
        launcher.stop()
