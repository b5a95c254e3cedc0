"""Driver profiles of the bridge: which arm interface it talks to, and how the gripper is commanded.

``sim``: ``sim_franka`` (or anything with its interface) — the equilibrium pose as
geometry_msgs/PoseStamped, the gripper as a sensor_msgs/JointState opening command, the measured
pose back.

``franka_ros2``: a real arm through franka_ros2 (Jazzy) — the Cartesian impedance controller's
equilibrium pose (PoseStamped), feedback from ``franka_robot_state_broadcaster``'s current pose and
``/joint_states``, and the Franka Hand through franka_gripper's actions (``franka_msgs/action/Move``,
``Grasp``, ``Homing``). ``franka_msgs`` comes with franka_ros2, not with pip: the bridge imports it
only in this profile and only when the gripper is to be commanded, so a pip-only install stays free
of it; ``gripper: none`` runs the arm without the hand (e.g. a tool that needs no gripper, or a
first test of the arm alone).

The gripper through actions is binary, as a real hand is: a command above ``close_above`` grasps,
below ``open_below`` opens, and in between nothing changes (hysteresis, so a learner's command
near 0.5 does not fire a goal every step). Goals go out only when the decision changes.
"""

from __future__ import annotations

from dataclasses import dataclass

PROFILES = ("sim", "franka_ros2")
GRIPPER_MODES = ("joint_command", "franka_action", "none")
DEFAULT_GRIPPER = {"sim": "joint_command", "franka_ros2": "franka_action"}
FRANKA_MSGS_MISSING = (
    "gripper: franka_action needs the franka_msgs interfaces, which come with franka_ros2, not pip: install "
    "franka_ros2 (https://github.com/frankaemika/franka_ros2) and source its workspace "
    "(source <franka_ros2_ws>/install/setup.bash) before starting the bridge, or set gripper: none to run "
    "the arm without the hand"
)


class ProfileError(ValueError):
    """A profile/gripper combination that cannot run, with what to do about it."""


def check_clock(profile: str, clock_mode: str) -> None:
    """A real arm does not wait for commands: the franka_ros2 profile runs in realtime only."""
    if profile == "franka_ros2" and clock_mode != "realtime":
        raise ProfileError(f"profile franka_ros2 drives a real arm, which runs in realtime; "
                           f"got clock_mode {clock_mode!r}")


def resolve_gripper(profile: str, gripper: str) -> str:
    """The gripper mode to use: ``gripper`` if given, else the profile's default; checked against the profile."""
    if profile not in PROFILES:
        raise ProfileError(f"profile must be one of {', '.join(PROFILES)}; got {profile!r}")
    mode = gripper or DEFAULT_GRIPPER[profile]
    if mode not in GRIPPER_MODES:
        raise ProfileError(f"gripper must be one of {', '.join(GRIPPER_MODES)} (or empty for the profile's "
                           f"default); got {gripper!r}")
    if profile == "sim" and mode == "franka_action":
        raise ProfileError("gripper: franka_action is the real hand's interface; the sim profile takes "
                           "joint_command or none")
    return mode


@dataclass(frozen=True)
class FrankaGripperConfig:
    """franka_gripper's action interface (the ``franka_ros2`` profile with ``gripper: franka_action``)."""

    action_namespace: str = "/fr3_gripper"  # franka_gripper's node: /fr3_gripper (or /panda_gripper on a Panda)
    open_width: float = 0.08  # metres between the fingers when open (Franka Hand: 8 cm)
    grasp_width: float = 0.0  # expected object width for Grasp, metres
    epsilon_inner: float = 0.08  # Grasp succeeds for any width in [width - inner, width + outer]
    epsilon_outer: float = 0.08
    speed: float = 0.1  # finger speed, m/s
    force: float = 20.0  # grasping force, N
    close_above: float = 0.6  # learner gripper command above this grasps …
    open_below: float = 0.4  # … below this opens; in between, no new goal
    homing_on_start: bool = False  # run Homing once when the bridge starts (calibrates the fingers)

    def __post_init__(self) -> None:
        if not 0.0 <= self.open_below < self.close_above <= 1.0:
            raise ValueError(f"need 0 <= open_below < close_above <= 1, got {self.open_below}, {self.close_above}")
        for name in ("open_width", "epsilon_inner", "epsilon_outer", "speed", "force"):
            if not getattr(self, name) > 0:
                raise ValueError(f"gripper {name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.grasp_width <= self.open_width:
            raise ValueError(f"grasp_width must be in [0, open_width], got {self.grasp_width}")

    def action_name(self, action: str) -> str:
        return f"{self.action_namespace.rstrip('/')}/{action}"


class GripperLatch:
    """Turns a stream of gripper commands in [0, 1] into the few goals a real hand takes ("grasp"/"move")."""

    def __init__(self, close_above: float, open_below: float) -> None:
        self.close_above = close_above
        self.open_below = open_below
        self.state: str | None = None  # None until the first decisive command

    def update(self, command: float) -> str | None:
        """The goal to send now ("grasp" or "move"), or None when nothing changes."""
        if command >= self.close_above:
            wanted = "grasp"
        elif command <= self.open_below:
            wanted = "move"
        else:
            return None
        if wanted == self.state:
            return None
        self.state = wanted
        return wanted
