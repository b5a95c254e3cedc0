"""``flora doctor`` against a live sim standing in for a robot PC: a good config passes, a bad one says what is
wrong."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.integration.ros_harness import launch
from tests.unit.test_reward import REACH, artifact

pytestmark = pytest.mark.slow
CONFIG = Path(__file__).resolve().parents[2] / "config" / "robots" / "sim_realtime.yaml"


def doctor(config: Path, ros_env: dict, timeout_s: float = 3.0) -> tuple[int, str]:
    run = subprocess.run([sys.executable, "-m", "flora.cli", "doctor", "--config", str(config),
                          "--timeout", str(timeout_s)], env=ros_env, capture_output=True, text=True, timeout=120)
    return run.returncode, run.stdout + run.stderr


def write_config(tmp_path: Path, name: str, **changes: dict) -> Path:
    raw = yaml.safe_load(CONFIG.read_text())
    for section, values in changes.items():
        raw[section] = {**(raw.get(section) or {}), **values}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_doctor_passes_on_the_sim_and_names_what_a_bad_config_gets_wrong(tmp_path: Path, ros_env: dict,
                                                                         participant) -> None:
    reward = artifact(REACH).save(tmp_path / "reward.yaml")
    sim = dict(yaml.safe_load(CONFIG.read_text())["extra_nodes"][0])
    sim["parameters"] = {**sim["parameters"], "image_size": 64}
    launcher = participant.watch(launch([sim], tmp_path / "logs", ros_env))
    try:
        participant.spin_until(lambda: participant.node.count_publishers("/camera/camera/color/camera_info") >= 1,
                               60, "the sim's camera")
        # Expected rates at half the sim's 10 Hz: a loaded test machine must not turn OK into WARN.
        good = write_config(tmp_path, "good", reward={"artifact": str(reward)}, camera={"rate_hz": 5.0},
                            driver={"current_pose_rate_hz": 5.0, "joint_states_rate_hz": 5.0})
        code, out = doctor(good, ros_env, timeout_s=10.0)  # a new process's discovery is slow on a loaded machine
        assert code == 0, out
        for topic in ("/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw",
                      "/camera/camera/color/camera_info", "/franka_robot_state_broadcaster/current_pose",
                      "/joint_states"):
            assert f"OK    topic {topic}:" in out, out
        assert "OK    camera intrinsics:" in out and "OK    reward program:" in out
        assert "FAIL" not in out

        bad = write_config(tmp_path, "bad", reward={"artifact": str(tmp_path / "missing.yaml")},
                           camera={"color": "/camera/typo/image_raw", "rate_hz": 100.0},
                           limits={"max_step_translation": 0.2})
        code, out = doctor(bad, ros_env)
        assert code == 1, out
        assert "FAIL  topic /camera/typo/image_raw: nobody publishes it" in out
        assert "WARN  topic /camera/camera/color/camera_info:" in out and "expected 100 Hz" in out
        assert "FAIL  reward artifact: cannot load" in out
        assert "WARN  max_step_translation: 0.2 m is large" in out
    finally:
        launcher.stop()


def test_doctor_reports_an_invalid_config_instead_of_crashing(tmp_path: Path, ros_env: dict) -> None:
    broken = write_config(tmp_path, "broken", limits={"workspace_low": [0.8, -0.3, 0.0]})
    code, out = doctor(broken, ros_env, timeout_s=0.5)
    assert code == 1
    assert "FAIL  config:" in out and "limits" in out and "must be below workspace_high" in out
