"""sim_franka + franka_bridge as real processes over DDS: actions move the sim arm, safety holds.

The test process plays the learner: it publishes flora_msgs/Action and watches the driver topics.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flora.robot.safety import BridgeLimits
from flora_msgs_py import convert, sensors
from tests.integration.ros_harness import TestParticipant, launch, node_log

pytestmark = pytest.mark.slow
LIMITS = BridgeLimits()


# A workspace box a few centimetres beyond the home pose (x 0.42 m), so the arm reaches its face quickly.
WORKSPACE_HIGH = (0.52, 0.35, 0.45)


def graph(clock_mode: str, **sim: object) -> list[dict]:
    return [
        {"name": "sim_franka", "module": "flora_nodes.sim_franka",
         "parameters": {"task": "box_open", "clock_mode": clock_mode, "image_size": 64, **sim}},
        {"name": "franka_bridge", "module": "flora_nodes.franka_bridge",
         "parameters": {"clock_mode": clock_mode, "limits.workspace_high": list(WORKSPACE_HIGH)}},
    ]


class Learner:
    """The learner's side of the bridge: actions out, measured poses in."""

    def __init__(self, participant: TestParticipant) -> None:
        from flora_msgs.msg import Action
        from geometry_msgs.msg import PoseStamped
        from std_msgs.msg import String

        self.p = participant
        self.poses = participant.record(PoseStamped, "/franka_robot_state_broadcaster/current_pose")
        self.status = participant.record(String, "/flora/bridge/status")
        self.actions = participant.publisher(Action, "/flora/action")
        self.step = 0

    def wait_ready(self, seed: int = 0) -> None:
        """Wait until sim and bridge see each other and us, then reset: its first frame reaches everyone."""
        from flora_msgs.srv import ResetEpisode

        node = self.p.node
        pose_topic = "/franka_robot_state_broadcaster/current_pose"
        self.p.spin_until(lambda: node.count_publishers(pose_topic) >= 1 and node.count_subscribers(pose_topic) >= 2
                          and self.actions.get_subscription_count() >= 1, 60, "sim and bridge to come up")
        self.p.spin_for(0.3)  # matching is symmetric but not simultaneous
        reply = self.p.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(seed=seed))
        assert reply.ok, reply.message
        self.p.spin_until(lambda: bool(self.poses), 20, "the first frame of the episode")
        # The bridge drops actions until it has a measured pose, and its subscription may match after
        # ours: in lockstep a dropped first action would leave the sim waiting for ever.
        self.p.spin_until(lambda: bool(self.status) and self.bridge_state() != "waiting_for_driver", 20,
                          "the bridge to have the arm's pose")

    def bridge_state(self) -> str:
        return json.loads(self.status[-1].data)["state"]

    def position(self) -> np.ndarray:
        return sensors.pose_from_msg(self.poses[-1])[0]

    def act(self, delta: list[float], gripper: float = 0.0, expect_step: bool = True) -> None:
        """Send one action stamped with the latest frame; in lockstep wait for the frame it causes."""
        count = len(self.poses)
        self.step += 1
        stamp = convert.stamp_ns_of(self.poses[-1])
        self.actions.publish(convert.to_ros("flora_msgs/msg/Action",
                                            convert.action_fields(delta, gripper, stamp, 1, self.step)))
        if expect_step:
            self.p.spin_until(lambda: len(self.poses) > count, 20, f"the frame after action {self.step}")



def test_actions_move_the_arm_and_bad_actions_hold(tmp_path: Path, ros_env: dict, participant) -> None:
    launcher = participant.watch(launch(graph("lockstep"), tmp_path / "logs", ros_env))
    try:
        learner = Learner(participant)
        learner.wait_ready()
        start = learner.position()
        for _ in range(5):
            learner.act([0.01, 0.0, 0.0])
        moved = learner.position() - start
        # Each delta is relative to the measured pose, which lags the target: 5 × 1 cm gives 2–5 cm.
        assert 0.015 < moved[0] < 0.055 and abs(moved[1]) < 0.005 and abs(moved[2]) < 0.005, moved

        # Malformed actions: rejected by the bridge, the sim steps with a hold, the arm stays.
        before = learner.position()
        learner.act([float("nan"), 0.0, 0.0])
        learner.act([0.01, 0.0])
        np.testing.assert_allclose(learner.position(), before, atol=0.002)
        log = node_log(launcher, "franka_bridge")
        assert "non-finite" in log and "3 (translation) or 6" in log

        # Out of the workspace: a target beyond the box is clipped onto it, never sent; the arm stays inside.
        from geometry_msgs.msg import PoseStamped

        targets = participant.record(PoseStamped, "/cartesian_impedance_controller/equilibrium_pose")
        for _ in range(50):  # hold actions until a target reaches us: a new subscription matches late under load
            learner.act([0.0, 0.0, 0.0])
            if targets:
                break
        participant.spin_for(0.3)
        targets.clear()
        for _ in range(15):
            learner.act([0.03, 0.0, 0.0])
        target_x = np.array([sensors.pose_from_msg(m)[0][0] for m in targets])
        assert len(target_x) == 15
        assert target_x.max() <= WORKSPACE_HIGH[0] + 1e-6
        assert np.isclose(target_x.max(), WORKSPACE_HIGH[0])  # the box's face was reached and held
        xs = [sensors.pose_from_msg(m)[0][0] for m in learner.poses]
        assert max(xs) <= WORKSPACE_HIGH[0] + 0.005
        assert "clipped by" in node_log(launcher, "franka_bridge")
        assert launcher.poll() is None
    finally:
        launcher.stop()


ACTION_STREAMER = """
import sys, time, rclpy
from flora_msgs.msg import Action
from flora_msgs_py import convert
rclpy.init(domain_id=int(sys.argv[1]))
node = rclpy.create_node("doomed_learner")
pub = node.create_publisher(Action, "/flora/action", 10)
step = 0
while True:
    step += 1
    pub.publish(convert.to_ros("flora_msgs/msg/Action", convert.action_fields([0.02, 0.0, 0.0], 0.0, 0, 1, step)))
    rclpy.spin_once(node, timeout_sec=0.05)
"""


def test_killed_learner_makes_the_arm_hold_within_the_watchdog_time(tmp_path: Path, ros_env: dict,
                                                                     participant) -> None:
    from geometry_msgs.msg import PoseStamped

    launcher = participant.watch(launch(graph("realtime", rate_hz=20.0), tmp_path / "logs", ros_env))
    streamer = None
    try:
        poses = participant.record(PoseStamped, "/franka_robot_state_broadcaster/current_pose")
        targets: list[tuple[float, np.ndarray]] = []  # (receive time, target) of the bridge's equilibrium pose
        participant.node.create_subscription(
            PoseStamped, "/cartesian_impedance_controller/equilibrium_pose",
            lambda m: targets.append((time.monotonic(), sensors.pose_from_msg(m)[0])), 50)
        participant.spin_until(lambda: len(poses) > 5, 60, "the realtime sim")  # realtime: frames keep coming
        start_x = sensors.pose_from_msg(poses[-1])[0][0]
        streamer = subprocess.Popen([sys.executable, "-c", ACTION_STREAMER, ros_env["ROS_DOMAIN_ID"]], env=ros_env)
        # Moved from where it stood, not "moving now": under load the arm may reach the workspace face
        # (10 cm away) before this process looks, and there it rightly stops.
        participant.spin_until(lambda: _x(poses[-1]) - start_x > 0.01 and len(targets) > 2, 60,
                               "the arm moving under the streamer")
        # Taken before the kill: reaping a process can take longer than the watchdog under load, and the
        # hold it triggers may arrive before ``wait`` returns.
        killed_at = time.monotonic()
        streamer.send_signal(signal.SIGKILL)
        streamer.wait(timeout=10)
        participant.spin_for(LIMITS.watchdog_timeout_s + 0.3)  # watchdog time plus a few 20 Hz sim steps
        settled = sensors.pose_from_msg(poses[-1])[0]
        participant.spin_for(1.0)
        assert time.monotonic() - killed_at < 5
        # The hold is the bridge's: once the watchdog fired, the target it sends no longer moves. The arm
        # then settles onto that target (under load the sim's pose lags, so its bound is looser).
        assert targets, "the bridge sent no target while the learner streamed actions"
        # The watchdog's hold: a target sent after the kill, at the measured pose, and nothing after it moves.
        after_kill = [t for at, t in targets if at > killed_at]
        assert after_kill, "no hold command after the learner died"
        late = [t for at, t in targets if at > killed_at + LIMITS.watchdog_timeout_s + 0.3]
        assert all(np.allclose(t, after_kill[-1], atol=1e-6) for t in late), "the target kept moving"
        final = sensors.pose_from_msg(poses[-1])[0]
        assert np.linalg.norm(final - after_kill[-1]) < 0.003, "the arm did not settle on the held pose"
        drift = np.linalg.norm(sensors.pose_from_msg(poses[-1])[0] - settled)
        assert drift < 0.01, f"arm kept moving {drift:.4f} m after the learner died"
        assert "watchdog: no valid action" in node_log(launcher, "franka_bridge")
    finally:
        if streamer is not None and streamer.poll() is None:
            streamer.kill()
        launcher.stop()


def _x(pose) -> float:
    return float(sensors.pose_from_msg(pose)[0][0])


def test_reset_service_and_bad_names(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.srv import ResetEpisode

    launcher = participant.watch(launch(graph("lockstep"), tmp_path / "logs", ros_env))
    try:
        ok = participant.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(seed=3, variant="view1"))
        assert ok.ok and ok.episode == 2, ok.message
        assert ok.first_frame_stamp.sec > 0  # the first frame of the episode, for EpisodeEvent START
        bad = participant.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(seed=3, variant="nope"))
        assert not bad.ok and "nope" in bad.message
        other = participant.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(task="peg_insert"))
        assert not other.ok and "peg_insert" in other.message
        assert launcher.poll() is None
    finally:
        launcher.stop()
    bad_launch = launch([{"name": "sim_franka", "module": "flora_nodes.sim_franka",
                          "parameters": {"task": "no_such_task"}}], tmp_path / "bad", ros_env)
    try:
        failure = bad_launch.wait(timeout_s=60)
        assert failure is not None and "unknown task 'no_such_task'" in failure
    finally:
        bad_launch.stop()
