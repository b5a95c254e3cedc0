"""The real node graph in lockstep against the MuJoCo sim: episodes run, every step is rewarded, the learner
updates, resumes from its checkpoint, and the arm holds when the learner dies."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from flora_msgs_py import sensors
from launch_scripts.launcher import GraphLauncher
from tests.e2e.graphs import episodes as read_episodes
from tests.e2e.graphs import graph_inputs, start_graph
from tests.integration.ros_harness import TestParticipant

pytestmark = pytest.mark.slow


def run_graph(tmp_path: Path, ros_env: dict, name: str, **learner: object) -> GraphLauncher:
    inputs = graph_inputs(tmp_path, demos=True)
    spec, artifact, demos = inputs["spec"], inputs["artifact"], inputs["demos"]
    overrides = {
        "sim_franka": {"image_size": 224},
        "roi": {"roi_spec": str(spec)},
        "tracker": {"roi_spec": str(spec)},
        "potential": {"artifact": str(artifact)},
        "reward": {"artifact": str(artifact)},
        "learner": {"run_dir": str(tmp_path / "run"), "max_episode_steps": 25, "frame_timeout_s": 10.0,
                    "rl.learning_starts": 16, "rl.batch_size": 32, "rl.hidden_dims": [64, 64],
                    "checkpoint_every": 25, "demo_dir": str(demos), "artifact": str(artifact),
                    "roi_spec": str(spec), **learner},
    }
    return start_graph("sim_lockstep.yaml", overrides, tmp_path / f"logs_{name}", ros_env)


def episodes(tmp_path: Path) -> list[dict]:
    return read_episodes(tmp_path / "run")


def test_lockstep_loop_trains_resumes_and_holds(tmp_path: Path, ros_env: dict) -> None:
    launcher = run_graph(tmp_path, ros_env, "first", max_env_steps=50)
    try:
        assert launcher.wait(timeout_s=240) is None and launcher.finished, launcher.failure
    finally:
        launcher.stop()
    rows = episodes(tmp_path)
    assert [int(r["steps"]) for r in rows] == [25, 25]  # every step closed by its reward: nothing abandoned
    assert rows[-1]["critic_loss"] != ""  # the learner updated
    learner_log = (tmp_path / "logs_first" / "learner.log").read_text()
    assert "abandoning" not in learner_log and "critic updates" in learner_log
    assert "demo buffer: " in learner_log and "from 2 demos" in learner_log  # RLPD's 50/50 offline half

    # Resume: the same run directory continues from the checkpoint, never starting over.
    launcher = run_graph(tmp_path, ros_env, "resumed", max_env_steps=75, resume=True)
    participant = TestParticipant(int(ros_env["ROS_DOMAIN_ID"]), "e2e_watcher")
    try:
        from geometry_msgs.msg import PoseStamped

        poses = participant.record(PoseStamped, "/franka_robot_state_broadcaster/current_pose")
        participant.watch(launcher)
        participant.spin_until(lambda: len(poses) > 10, 240, "the resumed run to move the arm")
        # Kill the learner mid-episode: no more actions, the lockstep sim (and so the arm) holds.
        learner = launcher.node("learner")
        learner.send_signal(signal.SIGKILL)
        learner.wait(timeout=20)
        participant.launchers.clear()  # the learner's death is the point of this part
        participant.spin_for(1.0)
        held = sensors.pose_from_msg(poses[-1])[0]
        count = len(poses)
        participant.spin_for(2.0)
        assert len(poses) == count  # no new frames: the sim is not being driven
        assert np.allclose(sensors.pose_from_msg(poses[-1])[0], held)
        bridge_log = (tmp_path / "logs_resumed" / "franka_bridge.log").read_text()
        deadline = time.monotonic() + 10
        while "watchdog: no valid action" not in bridge_log and time.monotonic() < deadline:
            time.sleep(0.2)
            bridge_log = (tmp_path / "logs_resumed" / "franka_bridge.log").read_text()
        assert "watchdog: no valid action" in bridge_log
    finally:
        participant.close()
        launcher.stop()
    resumed_log = (tmp_path / "logs_resumed" / "learner.log").read_text()
    assert "50 env steps so far" in resumed_log
