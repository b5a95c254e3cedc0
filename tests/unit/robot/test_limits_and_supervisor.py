"""Table floor, speed bound, e-stop latch and go-home logic of the bridge (ROS-free)."""

from __future__ import annotations

import numpy as np
import pytest

from flora.robot.safety import BridgeLimits, Pose, SafetyFilter
from flora.robot.supervisor import EstopLatch, HomeConfig, Homing, home_delta, pose_error


def test_table_raises_the_floor_and_a_box_below_the_table_is_refused() -> None:
    limits = BridgeLimits(workspace_low=(0.3, -0.3, 0.0), table_height=0.05, table_clearance=0.01)
    assert limits.floor_z == pytest.approx(0.06)
    command = SafetyFilter(limits).act([0.0, 0.0, -0.03], 0.0, Pose.of([0.5, 0.0, 0.07]), now=0.0,
                                       rate_limited=False)
    assert command.target.position[2] == pytest.approx(0.06) and "workspace" in command.clipped
    with pytest.raises(ValueError, match="below the table"):
        BridgeLimits(workspace_high=(0.75, 0.35, 0.05), table_height=0.05)
    with pytest.raises(ValueError, match="table_clearance"):
        BridgeLimits(table_clearance=-0.01)


def test_speed_bound_caps_the_lead_in_realtime_only() -> None:
    limits = BridgeLimits(max_step_translation=0.05, max_translation_speed=0.1, max_command_rate_hz=1000.0)
    measured = Pose.of([0.5, 0.0, 0.2])
    f = SafetyFilter(limits)
    f.act([0.0, 0.0, 0.0], 0.0, measured, now=10.0)
    fast = f.act([0.04, 0.0, 0.0], 0.0, measured, now=10.02)  # 20 ms later: at most 0.1 m/s × 0.02 s = 2 mm
    assert np.linalg.norm(fast.target.position - measured.position) <= 0.002 + 1e-12
    assert "max_translation_speed" in fast.clipped
    later = f.act([0.04, 0.0, 0.0], 0.0, measured, now=20.0)  # a long pause credits one 0.1 s period, not 10 s
    assert np.linalg.norm(later.target.position - measured.position) <= 0.01 + 1e-12
    lockstep = SafetyFilter(limits).act([0.04, 0.0, 0.0], 0.0, measured, now=0.0, rate_limited=False)
    assert lockstep.target.position[0] == pytest.approx(0.54)  # wall-clock speed means nothing in lockstep


def test_estop_latches_and_clears_only_when_released() -> None:
    latch = EstopLatch()
    assert latch.clear() == (True, "e-stop was not latched")
    assert latch.signal(True) and latch.latched
    assert not latch.signal(True)  # already latched
    ok, message = latch.clear()
    assert not ok and "still asserted" in message and latch.latched
    latch.signal(False)
    assert latch.latched  # releasing the button alone does not resume motion
    ok, message = latch.clear()
    assert ok and not latch.latched and "cleared" in message
    assert latch.assertions == 1


def test_homing_reaches_home_through_the_filter_and_times_out() -> None:
    home = HomeConfig(position=(0.42, 0.0, 0.30), tolerance_m=0.005, timeout_s=5.0)
    limits = BridgeLimits()
    f = SafetyFilter(limits)
    measured = Pose.of([0.6, 0.2, 0.1], home.quaternion)
    homing = Homing(home, now=0.0)
    steps = 0
    while not homing.reached(measured):
        command = f.act(home_delta(measured, home), home.gripper, measured, now=steps * 0.1)
        step = command.target.position - measured.position
        assert np.all(np.abs(step) <= limits.max_step_translation + 1e-12)  # never faster than learning
        measured = command.target  # an ideal arm reaches each target
        steps += 1
        assert steps < 100
    assert pose_error(measured, home.pose)[0] <= 0.005 and steps >= 0.2 / limits.max_step_translation
    assert not homing.timed_out(now=4.9) and homing.timed_out(now=5.1)
    assert "cm from home" in homing.describe(measured)


def test_homing_checks_orientation_unless_told_not_to() -> None:
    home = HomeConfig(tolerance_rad=0.05)
    tilted = Pose.of(home.position, (0.0, 0.0, 0.0, 1.0))  # at the position, gripper up instead of down
    assert not Homing(home, now=0.0).reached(tilted)
    assert Homing(HomeConfig(use_orientation=False), now=0.0).reached(tilted)
    assert home_delta(tilted, home).shape == (6,)
    assert home_delta(tilted, HomeConfig(use_orientation=False)).shape == (3,)


@pytest.mark.parametrize(("kwargs", "problem"), [
    ({"tolerance_m": 0.0}, "tolerance_m"), ({"timeout_s": -1.0}, "timeout_s"), ({"gripper": 2.0}, "gripper"),
    ({"quaternion": (0.0, 0.0, 0.0, 0.0)}, "invalid pose"),
])
def test_bad_home_config_names_the_problem(kwargs: dict, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        HomeConfig(**kwargs)
