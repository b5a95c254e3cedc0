"""Turning learner actions into safe end-effector targets, and holding when actions stop.

The bridge between the learner and an arm's driver owns three guarantees, whatever the learner
sends: (1) a target never leaves the workspace box (whose floor is raised to the table height plus a
clearance) and never moves further than the per-step limits (and, in realtime, the speed bound) from
the arm's measured pose; (2) malformed actions (NaN, inf, wrong length) are rejected
with a reason and the arm holds; (3) when no valid action has arrived for ``watchdog_timeout_s``
(learner stalled or dead) the arm holds the pose it had when the watchdog fired.

Poses are position (x, y, z) in metres in the robot base frame and orientation as a unit
quaternion (x, y, z, w), the geometry_msgs convention. An action's ``delta`` is
(dx, dy, dz) or (dx, dy, dz, rx, ry, rz): metres, and a rotation vector in radians applied in
the base frame; ``gripper`` is in [0, 1] (0 open, 1 closed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

SPEED_WINDOW_S = 0.1  # the longest gap between commands the speed bound credits (one 10 Hz control period)


@dataclass(frozen=True)
class BridgeLimits:
    """Safety limits of the learner → driver bridge (node parameters come from these fields)."""

    workspace_low: tuple[float, float, float] = (0.25, -0.35, 0.0)
    """Lower corner of the allowed end-effector box, metres, robot base frame."""
    workspace_high: tuple[float, float, float] = (0.75, 0.35, 0.45)
    """Upper corner of the allowed end-effector box, metres."""
    table_height: float = 0.0
    """z of the table surface in the base frame, metres (the sim's table top is z = 0)."""
    table_clearance: float = 0.0
    """Targets stay at least this far above the table: the floor is max(workspace_low z, table + clearance)."""
    max_step_translation: float = 0.04
    """Largest translation of one command from the measured pose, metres (per axis). The sim's scripted demos lead
    the measured pose by up to 3.6 cm (``flora.sim.record.executed_action``), so 4 cm lets the policy move as they
    did; a real arm's config sets its own."""
    max_step_rotation: float = 0.3
    """Largest rotation of one command from the measured orientation, radians (demos: up to 0.26)."""
    max_command_rate_hz: float = 50.0
    """Commands closer together than 1 / rate are dropped (the driver is not flooded)."""
    watchdog_timeout_s: float = 0.2
    """Hold position when no valid action arrived for this long."""
    max_translation_speed: float = 0.5
    """Realtime only, m/s: a command's translation from the measured pose is at most this × the time since the
    previous command (counted as at most 0.1 s), so the target leads the arm by no more than one period at
    this speed. The default (5 cm per 10 Hz period) rarely binds; a real arm's config sets it lower."""

    def __post_init__(self) -> None:
        low, high = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(np.isfinite(low)) or not np.all(np.isfinite(high)):
            raise ValueError("workspace_low/high must be three finite numbers each")
        if np.any(low >= high):
            raise ValueError(f"workspace_low {tuple(low)} must be below workspace_high {tuple(high)} on every axis")
        for name in ("max_step_translation", "max_step_rotation", "max_command_rate_hz", "watchdog_timeout_s",
                     "max_translation_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        for name in ("table_height", "table_clearance"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        if self.table_clearance < 0:
            raise ValueError(f"table_clearance must be >= 0, got {self.table_clearance}")
        if self.floor_z >= high[2]:
            raise ValueError(
                f"the workspace box (top z {high[2]}) lies entirely below the table plus clearance "
                f"({self.table_height} + {self.table_clearance} m)"
            )

    @property
    def floor_z(self) -> float:
        """The lowest z a target may have: the box's bottom or the table plus clearance, whichever is higher."""
        return max(float(self.workspace_low[2]), float(self.table_height) + float(self.table_clearance))

    @property
    def low(self) -> np.ndarray:
        """The effective lower corner of the box (z raised to :attr:`floor_z`)."""
        return np.array([self.workspace_low[0], self.workspace_low[1], self.floor_z], dtype=float)


@dataclass(frozen=True)
class Pose:
    position: np.ndarray
    quaternion: np.ndarray  # x, y, z, w

    @staticmethod
    def of(position: object, quaternion: object = (0.0, 0.0, 0.0, 1.0)) -> Pose:
        p = np.asarray(position, dtype=float).reshape(3)
        q = np.asarray(quaternion, dtype=float).reshape(4)
        norm = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(p)) and np.isfinite(norm) and norm > 1e-9):
            raise ValueError(f"invalid pose: position {p}, quaternion {q}")
        return Pose(p, q / norm)


@dataclass(frozen=True)
class Command:
    """What the bridge sends the driver, and why."""

    target: Pose
    gripper: float
    hold: bool  # True when this is a hold, not the learner's action
    clipped: tuple[str, ...] = ()  # which limits changed the action
    reason: str = ""


class ActionError(ValueError):
    """A malformed action; the bridge holds instead of executing it."""


@dataclass
class SafetyFilter:
    """Stateful filter between learner actions and driver targets (one per arm)."""

    limits: BridgeLimits = field(default_factory=BridgeLimits)
    _last_action_time: float | None = None
    _last_command_time: float | None = None
    _holding: Pose | None = None
    _silence_reported: bool = False  # the watchdog reported a silence without anchoring a hold
    _gripper: float = 0.0

    def validate(self, delta: object, gripper: object) -> tuple[np.ndarray, float]:
        d = np.asarray(delta, dtype=float).reshape(-1) if delta is not None else np.zeros(0)
        if d.size not in (3, 6):
            raise ActionError(
                f"action delta must have 3 (translation) or 6 (translation + rotation) values, got {d.size}"
            )
        if not np.all(np.isfinite(d)):
            raise ActionError(f"action delta has non-finite values: {d.tolist()}")
        try:
            g = float(gripper)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ActionError(f"gripper command {gripper!r} is not a number") from None
        if not math.isfinite(g):
            raise ActionError(f"gripper command is not finite: {g}")
        return d, g

    def act(
        self, delta: object, gripper: object, measured: Pose, now: float, rate_limited: bool = True
    ) -> Command | None:
        """A command for a learner action, or a hold when it is malformed; None when rate-limited.

        ``rate_limited=False`` is for lockstep simulation, where wall-clock rate means nothing.
        """
        try:
            d, g = self.validate(delta, gripper)
        except ActionError as exc:
            return self._hold(measured, str(exc))
        self._last_action_time = now
        min_interval = 1.0 / self.limits.max_command_rate_hz
        if rate_limited and self._last_command_time is not None and now - self._last_command_time < min_interval:
            return None
        previous = self._last_command_time
        self._last_command_time = now
        self._holding = None
        self._silence_reported = False
        clipped: list[str] = []

        step = np.clip(d[:3], -self.limits.max_step_translation, self.limits.max_step_translation)
        if not np.array_equal(step, d[:3]):
            clipped.append("max_step_translation")
        if rate_limited:
            # Speed bound: the time since the previous command, counted as at most one 10 Hz period so a
            # pause does not license a jump (the step limit above still caps each command).
            dt = SPEED_WINDOW_S if previous is None else min(max(now - previous, 0.0), SPEED_WINDOW_S)
            reach = self.limits.max_translation_speed * dt
            norm = float(np.linalg.norm(step))
            if norm > reach:
                step = step * (reach / norm)
                clipped.append("max_translation_speed")
        wanted = measured.position + step
        low, high = self.limits.low, np.asarray(self.limits.workspace_high)
        position = np.clip(wanted, low, high)
        if not np.array_equal(position, wanted):
            clipped.append("workspace")

        orientation = measured.quaternion
        if d.size == 6:
            rotvec = d[3:]
            angle = float(np.linalg.norm(rotvec))
            if angle > self.limits.max_step_rotation:
                rotvec = rotvec * (self.limits.max_step_rotation / angle)
                clipped.append("max_step_rotation")
            orientation = (Rotation.from_rotvec(rotvec) * Rotation.from_quat(measured.quaternion)).as_quat()

        gripper_cmd = float(np.clip(g, 0.0, 1.0))
        if gripper_cmd != g:
            clipped.append("gripper_range")
        self._gripper = gripper_cmd
        return Command(Pose.of(position, orientation), gripper_cmd, hold=False, clipped=tuple(clipped))

    def check_watchdog(self, measured: Pose, now: float, anchor: bool = True) -> Command | None:
        """A hold command the first time actions have been missing for longer than the timeout.

        ``anchor=False`` is for a caller that only reports the silence and sends nothing (lockstep: the
        sim does not move without commands): the pose is not kept as the hold, so a later hold (a bad
        action) holds where the arm is then, not where a possibly older measurement had it.
        """
        if self._holding is not None or self._silence_reported:
            return None
        if self._last_action_time is not None and now - self._last_action_time <= self.limits.watchdog_timeout_s:
            return None
        silent = "never received" if self._last_action_time is None else f"{now - self._last_action_time:.3f} s"
        reason = f"watchdog: no valid action for {silent}"
        if not anchor:
            self._silence_reported = True
            return Command(measured, self._gripper, hold=True, reason=reason)
        return self._hold(measured, reason)

    def hold(self, measured: Pose, reason: str) -> Command:
        """Hold where the arm is now (e-stop, homing aborted): the same hold a bad action gets."""
        return self._hold(measured, reason)

    def _hold(self, measured: Pose, reason: str) -> Command:
        if self._holding is None:
            # Hold exactly where the arm is: moving it anywhere, even into the box, is not a hold.
            self._holding = measured
        return Command(self._holding, self._gripper, hold=True, reason=reason)

    @property
    def holding(self) -> bool:
        return self._holding is not None or self._silence_reported
