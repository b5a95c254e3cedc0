"""What the bridge decides above single actions: the e-stop latch and the go-home motion (ROS-free).

E-stop contract: a ``true`` on the e-stop topic latches a hold at once; while latched no learner
action and no homing moves the arm. The latch is cleared only by an explicit clear request, and
only while the topic's last value is ``false`` (the operator has released the button): a released
button alone never resumes motion, and a clear while the button is still pressed is refused with a
reason. This is a software stop in front of the driver; it does not replace the arm's own
hardware e-stop.

Going home: the target moves towards the home pose through the same safety filter as learner
actions (step limits, workspace box, speed, rate), so homing is never faster or wider than
learning; it is done once the measured pose is within tolerance, and fails after a timeout.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flora.robot.safety import Pose

# The sim's home TCP pose for box_open / peg_insert: 42 cm in front of the base, 30 cm up, gripper down.
SIM_HOME_POSITION = (0.42, 0.0, 0.30)
GRIPPER_DOWN_XYZW = (0.7071067811865476, 0.7071067811865476, 0.0, 0.0)


class EstopLatch:
    """The latched software e-stop."""

    def __init__(self) -> None:
        self.asserted = False  # the topic's last value
        self.latched = False
        self.assertions = 0

    def signal(self, value: bool) -> bool:
        """Record the topic's value; True when this call latched a new stop."""
        self.asserted = bool(value)
        if self.asserted and not self.latched:
            self.latched = True
            self.assertions += 1
            return True
        return False

    def clear(self) -> tuple[bool, str]:
        """Try to clear the latch: (cleared, message)."""
        if not self.latched:
            return True, "e-stop was not latched"
        if self.asserted:
            return False, "e-stop is still asserted (last value true): release it first, then clear"
        self.latched = False
        return True, "e-stop cleared: actions move the arm again"


@dataclass(frozen=True)
class HomeConfig:
    """The home pose and when the arm counts as there."""

    position: tuple[float, float, float] = SIM_HOME_POSITION
    """Home TCP position, metres, base frame (must lie inside the workspace box)."""
    quaternion: tuple[float, float, float, float] = GRIPPER_DOWN_XYZW
    """Home TCP orientation x, y, z, w."""
    use_orientation: bool = True
    """False: home the position only (an arm or sim task without orientation control)."""
    tolerance_m: float = 0.01
    """Done when the measured position is this close (Euclidean)."""
    tolerance_rad: float = 0.1
    """… and the orientation this close (when use_orientation)."""
    timeout_s: float = 30.0
    """Give up (and hold) after this long."""
    gripper: float = 0.0
    """Gripper command sent while homing (0 open)."""

    def __post_init__(self) -> None:
        Pose.of(self.position, self.quaternion)  # finite, non-zero quaternion
        for name in ("tolerance_m", "tolerance_rad", "timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"home {name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.gripper <= 1.0:
            raise ValueError(f"home gripper must be in [0, 1], got {self.gripper}")

    @property
    def pose(self) -> Pose:
        return Pose.of(self.position, self.quaternion)


def pose_error(measured: Pose, goal: Pose) -> tuple[float, float]:
    """(position error in metres, orientation error in radians) of ``measured`` from ``goal``."""
    distance = float(np.linalg.norm(goal.position - measured.position))
    angle = (Rotation.from_quat(goal.quaternion) * Rotation.from_quat(measured.quaternion).inv()).magnitude()
    return distance, float(angle)


def home_delta(measured: Pose, home: HomeConfig) -> np.ndarray:
    """The action delta (translation + rotation vector) from ``measured`` straight to home; the filter clips it."""
    translation = home.pose.position - measured.position
    if not home.use_orientation:
        return translation
    turn = (Rotation.from_quat(home.pose.quaternion) * Rotation.from_quat(measured.quaternion).inv()).as_rotvec()
    return np.concatenate([translation, turn])


class Homing:
    """One go-home request: whether it is done, failed, or still moving."""

    def __init__(self, home: HomeConfig, now: float | None = None) -> None:
        self.home = home
        self.started = time.monotonic() if now is None else now

    def reached(self, measured: Pose) -> bool:
        distance, angle = pose_error(measured, self.home.pose)
        return distance <= self.home.tolerance_m and (not self.home.use_orientation or angle <= self.home.tolerance_rad)

    def timed_out(self, now: float | None = None) -> bool:
        return (time.monotonic() if now is None else now) - self.started > self.home.timeout_s

    def describe(self, measured: Pose) -> str:
        distance, angle = pose_error(measured, self.home.pose)
        text = f"{distance * 100:.1f} cm from home"
        return text + (f", {np.degrees(angle):.0f}° off" if self.home.use_orientation else "")
