"""Bridge profiles and the real hand's binary gripper (ROS-free)."""

from __future__ import annotations

import pytest

from flora.robot.profile import (
    FRANKA_MSGS_MISSING,
    FrankaGripperConfig,
    GripperLatch,
    ProfileError,
    check_clock,
    resolve_gripper,
)


def test_profile_defaults_and_bad_combinations() -> None:
    assert resolve_gripper("sim", "") == "joint_command"
    assert resolve_gripper("franka_ros2", "") == "franka_action"
    assert resolve_gripper("franka_ros2", "none") == "none"
    with pytest.raises(ProfileError, match="profile must be one of"):
        resolve_gripper("ur5", "")
    with pytest.raises(ProfileError, match="gripper must be one of"):
        resolve_gripper("franka_ros2", "suction")
    with pytest.raises(ProfileError, match="sim profile"):
        resolve_gripper("sim", "franka_action")
    assert "install franka_ros2" in FRANKA_MSGS_MISSING and "source its workspace" in FRANKA_MSGS_MISSING
    assert "gripper: none" in FRANKA_MSGS_MISSING
    check_clock("sim", "lockstep")
    check_clock("franka_ros2", "realtime")
    with pytest.raises(ProfileError, match="realtime"):
        check_clock("franka_ros2", "lockstep")


def test_gripper_latch_sends_a_goal_only_when_the_decision_changes() -> None:
    latch = GripperLatch(close_above=0.6, open_below=0.4)
    goals = [latch.update(c) for c in (0.5, 0.1, 0.0, 0.45, 0.55, 0.7, 1.0, 0.5, 0.3, 0.9)]
    assert goals == [None, "move", None, None, None, "grasp", None, None, "move", "grasp"]


def test_gripper_config_checks_and_action_names() -> None:
    cfg = FrankaGripperConfig(action_namespace="/panda_gripper/")
    assert cfg.action_name("grasp") == "/panda_gripper/grasp"
    with pytest.raises(ValueError, match="open_below < close_above"):
        FrankaGripperConfig(open_below=0.7, close_above=0.6)
    with pytest.raises(ValueError, match="force"):
        FrankaGripperConfig(force=0.0)
    with pytest.raises(ValueError, match="grasp_width"):
        FrankaGripperConfig(grasp_width=0.2)
