"""The bridge's safety filter: every target inside the box and the step limits; bad actions and silence hold."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from flora.robot.safety import BridgeLimits, Pose, SafetyFilter

LIMITS = BridgeLimits()
finite = st.floats(-10, 10, allow_nan=False)


def inside_pose(draw: st.DrawFn) -> Pose:
    low, high = np.array(LIMITS.workspace_low), np.array(LIMITS.workspace_high)
    u = np.array([draw(st.floats(0, 1)) for _ in range(3)])
    q = Rotation.from_rotvec([draw(st.floats(-3, 3)) for _ in range(3)]).as_quat()
    return Pose.of(low + u * (high - low), q)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_targets_respect_workspace_and_step_limits(data: st.DataObject) -> None:
    measured = inside_pose(data.draw)
    delta = data.draw(st.lists(finite, min_size=6, max_size=6))
    gripper = data.draw(st.floats(-2, 3, allow_nan=False))
    command = SafetyFilter(LIMITS).act(delta, gripper, measured, now=1.0)
    assert command is not None and not command.hold
    p = command.target.position
    assert np.all(p >= np.array(LIMITS.workspace_low) - 1e-12) and np.all(p <= np.array(LIMITS.workspace_high) + 1e-12)
    assert np.all(np.abs(p - measured.position) <= LIMITS.max_step_translation + 1e-12)
    turned = Rotation.from_quat(command.target.quaternion) * Rotation.from_quat(measured.quaternion).inv()
    assert turned.magnitude() <= LIMITS.max_step_rotation + 1e-9
    assert 0.0 <= command.gripper <= 1.0


def test_small_action_is_executed_exactly() -> None:
    measured = Pose.of([0.5, 0.0, 0.2])
    command = SafetyFilter(LIMITS).act([0.01, -0.02, 0.005], 1.0, measured, now=0.0)
    np.testing.assert_allclose(command.target.position, [0.51, -0.02, 0.205])
    assert command.clipped == () and command.gripper == 1.0


def test_out_of_workspace_action_is_clipped_never_executed() -> None:
    measured = Pose.of([0.74, 0.0, 0.01])
    command = SafetyFilter(LIMITS).act([0.02, 0.0, -0.02], 0.0, measured, now=0.0)
    assert command.target.position[0] == LIMITS.workspace_high[0]
    assert command.target.position[2] == LIMITS.workspace_low[2]
    assert "workspace" in command.clipped


@pytest.mark.parametrize(
    ("delta", "gripper", "problem"),
    [
        ([np.nan, 0, 0], 0.0, "non-finite"),
        ([0, 0, np.inf, 0, 0, 0], 0.0, "non-finite"),
        ([0.0, 0.0], 0.0, "3 \\(translation\\) or 6"),
        ([0.0] * 7, 0.0, "got 7"),
        ([0.0, 0.0, 0.0], float("nan"), "gripper command is not finite"),
        ([0.0, 0.0, 0.0], "open", "is not a number"),
    ],
)
def test_malformed_actions_hold(delta: list, gripper: object, problem: str) -> None:
    measured = Pose.of([0.5, 0.1, 0.2])
    command = SafetyFilter(LIMITS).act(delta, gripper, measured, now=0.0)
    assert command.hold
    assert command.target == measured
    assert re.search(problem, command.reason), command.reason


def test_watchdog_holds_once_after_the_timeout_then_resumes() -> None:
    f = SafetyFilter(LIMITS)
    measured = Pose.of([0.5, 0.0, 0.2])
    assert f.act([0.01, 0, 0], 0.0, measured, now=10.0) is not None
    assert f.check_watchdog(measured, now=10.0 + LIMITS.watchdog_timeout_s * 0.9) is None
    moved = Pose.of([0.51, 0.0, 0.2])
    hold = f.check_watchdog(moved, now=10.0 + LIMITS.watchdog_timeout_s * 1.1)
    assert hold is not None and hold.hold and hold.target == moved and "watchdog" in hold.reason
    assert f.check_watchdog(moved, now=11.0) is None  # one hold, not a stream of them
    assert f.holding
    resumed = f.act([0.0, 0.01, 0.0], 0.0, moved, now=11.5)
    assert resumed is not None and not resumed.hold and not f.holding


def test_a_reported_silence_does_not_anchor_a_later_hold() -> None:
    """Lockstep: the watchdog only reports; a bad action afterwards holds where the arm is by then."""
    f = SafetyFilter(LIMITS)
    stale = Pose.of([0.5, 0.0, 0.2])
    assert f.act([0.01, 0, 0], 0.0, stale, now=10.0) is not None
    report = f.check_watchdog(stale, now=11.0, anchor=False)
    assert report is not None and report.hold and "watchdog" in report.reason and f.holding
    assert f.check_watchdog(stale, now=12.0, anchor=False) is None  # reported once
    now_at = Pose.of([0.51, 0.0, 0.2])
    bad = f.act([float("nan"), 0, 0], 0.0, now_at, now=12.5)
    assert bad.hold and bad.target == now_at
    assert f.act([0.0, 0.01, 0.0], 0.0, now_at, now=13.0).hold is False and not f.holding
    assert f.check_watchdog(now_at, now=14.0, anchor=False) is not None  # a new silence is reported again


def test_watchdog_holds_when_no_action_ever_arrived() -> None:
    hold = SafetyFilter(LIMITS).check_watchdog(Pose.of([0.5, 0.0, 0.2]), now=0.0)
    assert hold is not None and "never received" in hold.reason


def test_rate_limit_drops_commands_that_come_too_fast() -> None:
    f = SafetyFilter(BridgeLimits(max_command_rate_hz=10.0))
    measured = Pose.of([0.5, 0.0, 0.2])
    assert f.act([0, 0, 0], 0, measured, now=0.0) is not None
    assert f.act([0, 0, 0], 0, measured, now=0.05) is None
    assert f.act([0, 0, 0], 0, measured, now=0.11) is not None


@pytest.mark.parametrize(
    "kwargs",
    [
        {"workspace_low": (0.5, 0, 0), "workspace_high": (0.4, 1, 1)},
        {"max_step_translation": 0.0},
        {"watchdog_timeout_s": float("nan")},
        {"workspace_low": (0, 0)},
    ],
)
def test_bad_limits_are_rejected(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        BridgeLimits(**kwargs)
