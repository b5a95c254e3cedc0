"""Faults of the realtime graph, with real processes: the camera stops publishing (the learner pauses the
episode, the arm holds, the episode resumes or ends invalid), the reward node is restarted mid-episode (the
episode is marked invalid and not trained on, the next one is scored by the new node), a reward node that
joins an episode mid-way scores none of it, and hardware resets (go home, wait for the operator's ready)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from flora_msgs_py import convert, sensors
from tests.e2e.graphs import episodes, realtime_overrides, restart_node, start_graph
from tests.integration.ros_harness import TestParticipant, launch, node_log
from tests.unit.test_reward import REACH, approach, artifact

pytestmark = pytest.mark.slow
POSE = "/franka_robot_state_broadcaster/current_pose"


class Watcher:
    """The test's view of the graph: episode events, actions and poses with their arrival times."""

    def __init__(self, participant: TestParticipant) -> None:
        from flora_msgs.msg import Action, EpisodeEvent
        from geometry_msgs.msg import PoseStamped

        self.p = participant
        self.events = participant.record(EpisodeEvent, "/flora/episode_event")
        self.actions: list[tuple[float, object]] = []
        self.poses: list[tuple[float, int, np.ndarray]] = []  # arrival time, stamp, position
        node = participant.node
        node.create_subscription(Action, "/flora/action", lambda m: self.actions.append((time.monotonic(), m)), 50)
        node.create_subscription(PoseStamped, POSE,
                                 lambda m: self.poses.append((time.monotonic(), convert.stamp_ns_of(m),
                                                              sensors.pose_from_msg(m)[0])), 50)

    def starts(self) -> list[int]:
        return [e.episode for e in self.events if e.event == convert.EPISODE_START]

    def ended(self, episode: int) -> bool:
        return any(e.event == convert.EPISODE_END and e.episode == episode for e in self.events)

    def acted(self, episode: int) -> int:
        return sum(m.episode == episode for _, m in self.actions)

    def acting_episode(self, actions: int = 3, timeout_s: float = 180) -> int:
        """Wait for an episode the learner has acted in ``actions`` times; its number."""
        def ready() -> bool:
            starts = self.starts()
            return bool(starts) and not self.ended(starts[-1]) and self.acted(starts[-1]) >= actions
        self.p.spin_until(ready, timeout_s, f"an episode with {actions} actions")
        return self.starts()[-1]

    def quiet_for(self, seconds: float) -> bool:
        return bool(self.actions) and time.monotonic() - self.actions[-1][0] > seconds


def row_of(run_dir: Path, episode: int) -> dict | None:
    if not (run_dir / "episodes.csv").exists():
        return None
    return next((r for r in episodes(run_dir) if int(r["episode"]) == episode), None)


def test_camera_stop_pauses_holds_resumes_then_ends_invalid(tmp_path: Path, ros_env: dict) -> None:
    run = tmp_path / "run"
    launcher = start_graph("sim_realtime.yaml", realtime_overrides(
        tmp_path, max_episode_steps=60, max_env_steps=10_000, pause_after_s=1.0, frame_timeout_s=6.0),
        tmp_path / "logs", ros_env)
    participant = TestParticipant(int(ros_env["ROS_DOMAIN_ID"]), "fault_watcher")
    camera = launcher.node("camera")
    try:
        participant.watch(launcher)
        w = Watcher(participant)
        episode = w.acting_episode()
        # 1. The camera stops: the learner stops acting, the bridge holds the arm.
        os.kill(camera.pid, signal.SIGSTOP)
        participant.spin_until(lambda: w.quiet_for(1.5), 30, "the learner to stop acting")
        window_start = time.monotonic()
        count = len(w.actions)
        participant.spin_for(1.5)
        assert len(w.actions) == count  # paused: no actions
        held = np.array([p for t, _, p in w.poses if t >= window_start])
        assert len(held) >= 3, "the sim runs on in realtime"
        assert np.abs(held - held[0]).max() < 0.003  # the arm holds (the bridge's watchdog)
        assert not w.ended(episode)
        # 2. The camera comes back before the timeout: the same episode goes on.
        os.kill(camera.pid, signal.SIGCONT)
        participant.spin_until(lambda: len(w.actions) > count, 30, "the learner to act again")
        assert all(m.episode == episode for _, m in w.actions[count:])
        # 3. It stops for longer than frame_timeout_s: the episode ends, invalid, and the next one starts.
        os.kill(camera.pid, signal.SIGSTOP)
        participant.spin_until(lambda: w.ended(episode), 60, f"episode {episode} to end")
        os.kill(camera.pid, signal.SIGCONT)
        participant.spin_until(lambda: len(w.starts()) > w.starts().index(episode) + 1
                               and w.acted(w.starts()[-1]) >= 2, 120, "the next episode to run")
        participant.spin_until(lambda: row_of(run, episode) is not None, 30, "the episode's row in episodes.csv")
    finally:
        if camera.poll() is None:
            os.kill(camera.pid, signal.SIGCONT)
        participant.close()
        launcher.stop()
    row = row_of(run, episode)
    assert row["valid"] == "0" and "no camera frame" in row["invalid_reason"], row
    # Two stops, so at least two pauses; on a loaded machine a frame late by pause_after_s adds one.
    assert int(row["pauses"]) >= 2 and int(row["ticks_paused"]) > 0, row
    assert row["transitions_kept"] == "0" and int(row["transitions_assembled"]) > 0, row
    assert int(row["steps"]) == int(row["transitions_assembled"]) + int(row["frames_dropped"]), row
    learner_log = (tmp_path / "logs" / "learner.log").read_text()
    assert "paused: no camera frame for" in learner_log and f"resumed episode {episode}" in learner_log


def test_reward_node_restart_marks_the_episode_invalid(tmp_path: Path, ros_env: dict) -> None:
    from flora_msgs.msg import RewardState

    run = tmp_path / "run"
    # frame_timeout_s well above a restart, so the new-publisher rule (not the timeout) ends the episode.
    launcher = start_graph("sim_realtime.yaml", realtime_overrides(
        tmp_path, max_episode_steps=60, max_env_steps=10_000, frame_timeout_s=30.0),
        tmp_path / "logs", ros_env, optional=("reward",))
    participant = TestParticipant(int(ros_env["ROS_DOMAIN_ID"]), "fault_watcher")
    restarted = None
    try:
        participant.watch(launcher)
        w = Watcher(participant)
        rewards = participant.record(RewardState, "/flora/reward")
        episode = w.acting_episode()
        reward = launcher.node("reward")
        reward.send_signal(signal.SIGKILL)
        reward.wait(timeout=20)
        participant.spin_for(0.5)  # what the old node sent before it died has arrived
        scored_before = {r.step for r in rewards if r.episode == episode}
        restarted = restart_node(launcher, "reward")
        participant.spin_until(lambda: w.ended(episode), 120, f"episode {episode} to end")
        assert restarted.poll() is None
        participant.spin_until(lambda: w.starts()[-1] != episode and w.acted(w.starts()[-1]) >= 3, 150,
                               "a later episode to run")
        following = w.starts()[-1]
        participant.spin_until(lambda: row_of(run, episode) is not None, 30, "the invalid episode's row")
    finally:
        participant.close()
        launcher.stop()
        if restarted is not None:
            restarted.send_signal(signal.SIGINT)
            try:
                restarted.wait(timeout=10)
            except Exception:
                restarted.kill()
                restarted.wait(timeout=10)
    rows = episodes(run)
    row = row_of(run, episode)
    assert row["valid"] == "0" and "new publisher of /flora/reward" in row["invalid_reason"], row
    assert row["transitions_kept"] == "0", row
    before = [r for r in rows if int(r["episode"]) < episode]
    assert int(row["env_steps"]) == (int(before[-1]["env_steps"]) if before else 0)  # nothing went to the buffer
    # The restarted node scored nothing of the episode it joined mid-way (no silently wrong rewards), and
    # scores the next one from its first frame (the learner acted 3 times in it: 2 transitions closed).
    assert scored_before and {r.step for r in rewards if r.episode == episode} == scored_before
    assert following > episode and any(r.episode == following for r in rewards)
    assert "Traceback" not in (tmp_path / "logs" / "reward.restarted.log").read_text()


def test_reward_node_scores_no_episode_it_joined_mid_way(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.msg import FlowState, RewardState, SuccessSignal

    path = artifact(REACH).save(tmp_path / "reward.yaml")
    launcher = participant.watch(launch([
        {"name": "potential", "module": "flora_nodes.potential", "parameters": {"artifact": str(path)}},
        {"name": "reward", "module": "flora_nodes.reward", "parameters": {"artifact": str(path)}},
    ], tmp_path / "logs", ros_env))
    try:
        rewards = participant.record(RewardState, "/flora/reward")
        flows_pub = participant.publisher(FlowState, "/flora/flow")
        success_pub = participant.publisher(SuccessSignal, "/flora/success")
        participant.spin_until(lambda: flows_pub.get_subscription_count() >= 1
                               and success_pub.get_subscription_count() >= 1
                               and participant.node.count_publishers("/flora/reward") >= 1, 60, "the reward nodes")
        flows = approach(8)

        def send(episode: int, first: int, last: int) -> None:
            for step in range(first, last):
                stamp = episode * 10_000_000_000 + step * 100_000_000
                success_pub.publish(convert.to_ros("flora_msgs/msg/SuccessSignal", convert.success_signal_fields(
                    False, "test", stamp, episode, step)))
                flows_pub.publish(convert.to_ros("flora_msgs/msg/FlowState", convert.flow_state_fields(
                    flows[step], stamp, episode, step)))

        # Whole two-frame episodes until one is rewarded: every link has matched (a message sent before
        # that is lost, and a lost first frame would make any episode look joined mid-way).
        warm = participant.warm_up(lambda e: send(e, 0, 2), lambda e: any(r.episode == e for r in rewards), 60,
                                   "the reward topic")
        rewards.clear()
        # Episode warm+1 as a restarted node sees it: from step 3 on (steps 0-2 went to its predecessor).
        # Episode warm+2 from its first frame.
        for episode, first in ((warm + 1, 3), (warm + 2, 0)):
            send(episode, first, len(flows))
        participant.spin_until(lambda: len(rewards) >= len(flows) - 1, 30, "the rewards of the second episode")
        participant.spin_for(0.5)
    finally:
        launcher.stop()
    assert [(r.episode, r.step) for r in rewards] == [(warm + 2, s) for s in range(1, len(flows))]
    assert f"joined episode {warm + 1} at step 3" in node_log(launcher, "reward")


def test_hardware_reset_goes_home_and_waits_for_the_operator(tmp_path: Path, ros_env: dict) -> None:
    from std_msgs.msg import Bool

    launcher = start_graph("sim_realtime.yaml", realtime_overrides(
        tmp_path, reset_mode="hardware", max_episode_steps=6, max_env_steps=10_000, ready_timeout_s=120.0),
        tmp_path / "logs", ros_env)
    participant = TestParticipant(int(ros_env["ROS_DOMAIN_ID"]), "operator")
    try:
        participant.watch(launcher)
        w = Watcher(participant)
        ready = participant.publisher(Bool, "/flora/operator/ready")
        participant.spin_until(lambda: ready.get_subscription_count() >= 1, 120, "the learner")
        # The learner moves the arm home, then waits: no episode starts without the operator.
        participant.spin_until(lambda: "Reset the objects for episode 1" in node_log(launcher, "learner"), 120,
                               "the operator prompt")
        participant.spin_for(2.0)
        assert w.starts() == [] and w.actions == []
        before_ready = w.poses[-1][1]
        ready.publish(Bool(data=True))
        participant.spin_until(lambda: w.starts() == [1] and w.acted(1) >= 2, 60, "episode 1 to run")
        start = next(e for e in w.events if e.event == convert.EPISODE_START)
        # Episode 1 begins with a frame after the operator's ready; at its end the next reset goes home again.
        participant.spin_until(lambda: w.ended(1), 60, "episode 1 to end")
        participant.spin_until(lambda: node_log(launcher, "learner").count("Reset the objects") >= 2, 120,
                               "the prompt for episode 2")
    finally:
        participant.close()
        launcher.stop()
    assert convert.stamp_ns_of(start) > before_ready
    assert all(convert.stamp_ns_of(m) >= convert.stamp_ns_of(start) for _, m in w.actions if m.episode == 1)
    row = row_of(tmp_path / "run", 1)
    assert row is not None and row["valid"] == "1" and int(row["transitions_assembled"]) > 0
