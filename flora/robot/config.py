"""One YAML per robot/camera setup: topic names, intrinsics source, limits, rates, reward, success, resets.

``config/robots/<setup>.yaml`` is what a robot PC changes; the node graph
(``launch_scripts/graphs/robot_realtime.yaml``) stays the same. :meth:`RobotConfig.node_parameters`
turns the file into parameters of the graph's nodes (``flora launch GRAPH --robot SETUP.yaml``;
``--set`` still wins), and ``flora doctor --config SETUP.yaml`` checks a PC against it. Every
section is checked by the dataclass the node itself uses (:class:`~flora.robot.safety.BridgeLimits`,
:class:`~flora.robot.supervisor.HomeConfig`, :class:`~flora.robot.success.SuccessConfig`, …), so a
value the bridge would refuse is refused here first, naming the file and the section.

Relative paths (reward artifact, RoI spec) are relative to the directory ``flora`` runs in.
``extra_nodes`` (graph-file node entries) are appended to the graph: the sim stand-in adds
``sim_franka`` there.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from flora.robot.profile import FrankaGripperConfig, ProfileError, check_clock, resolve_gripper
from flora.robot.safety import BridgeLimits
from flora.robot.success import SuccessConfig
from flora.robot.supervisor import HomeConfig
from flora.robot.topics import CameraTopics, DriverTopics

INTRINSICS_SOURCES = ("camera_info",)
RESET_MODES = ("hardware", "sim")
_TOP_KEYS = {"name", "description", "profile", "gripper", "clock_mode", "control_rate_hz", "base_frame_id", "camera",
             "driver",
             "limits", "home", "franka_gripper", "reward", "success", "reset", "extra_nodes"}


class RobotConfigError(ValueError):
    """A robot config that cannot be used; the message names the file, the section and the problem."""


@dataclass(frozen=True)
class CameraSetup:
    topics: CameraTopics = field(default_factory=CameraTopics)
    reliability: str = "best_effort"  # a RealSense driver publishes best-effort sensor data
    intrinsics: str = "camera_info"  # where intrinsics come from: the driver's camera_info topic
    rate_hz: float = 30.0  # expected colour/depth/camera_info rate

    def __post_init__(self) -> None:
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability must be 'reliable' or 'best_effort', got {self.reliability!r}")
        if self.intrinsics not in INTRINSICS_SOURCES:
            raise ValueError(f"intrinsics must be one of {INTRINSICS_SOURCES} (calibrate in the camera driver), "
                             f"got {self.intrinsics!r}")
        _positive("rate_hz", self.rate_hz)


@dataclass(frozen=True)
class DriverSetup:
    topics: DriverTopics = field(default_factory=DriverTopics)
    current_pose_rate_hz: float = 100.0  # expected (at least) rate of the measured pose
    joint_states_rate_hz: float = 100.0  # expected (at least) rate of /joint_states
    # A real arm's poses carry the driver's own stamps, never the camera frame's: the learner pairs a frame
    # with the nearest pose within this tolerance (its ``proprio_slop_s``; 0 = exact stamps, as the sim).
    pose_stamp_tolerance_s: float = 0.05

    def __post_init__(self) -> None:
        _positive("current_pose_rate_hz", self.current_pose_rate_hz)
        _positive("joint_states_rate_hz", self.joint_states_rate_hz)
        if not self.pose_stamp_tolerance_s >= 0:
            raise ValueError(f"pose_stamp_tolerance_s must be >= 0, got {self.pose_stamp_tolerance_s}")


@dataclass(frozen=True)
class ResetSetup:
    mode: str = "hardware"  # learner reset_mode: "hardware" (go home + operator ready) or "sim"
    ready_timeout_s: float = 300.0
    go_home_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        if self.mode not in RESET_MODES:
            raise ValueError(f"mode must be one of {RESET_MODES}, got {self.mode!r}")
        _positive("ready_timeout_s", self.ready_timeout_s)
        _positive("go_home_timeout_s", self.go_home_timeout_s)


@dataclass(frozen=True)
class RobotConfig:
    name: str
    profile: str = "franka_ros2"
    gripper: str = ""
    clock_mode: str = "realtime"
    control_rate_hz: float = 10.0
    base_frame_id: str = "base"  # frame of the equilibrium pose (franka_ros2: fr3_link0)
    camera: CameraSetup = field(default_factory=CameraSetup)
    driver: DriverSetup = field(default_factory=DriverSetup)
    limits: BridgeLimits = field(default_factory=BridgeLimits)
    home: HomeConfig = field(default_factory=HomeConfig)
    franka_gripper: FrankaGripperConfig = field(default_factory=FrankaGripperConfig)
    artifact: str = ""  # reward artifact (YAML from `flora learn`); may be set per run with --set
    roi_spec: str = ""  # RoI spec the artifact expects
    # The reward node counts a success only in the program's last stage (flora.reward.EpisodeReward):
    # for a success source that can be fooled, such as a classifier.
    confirm_success: bool = False
    success: SuccessConfig = field(default_factory=SuccessConfig)
    reset: ResetSetup = field(default_factory=ResetSetup)
    extra_nodes: tuple[Mapping[str, Any], ...] = ()
    source: str = "<robot config>"

    @staticmethod
    def load(path: str | Path) -> RobotConfig:
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise RobotConfigError(f"{path}: cannot read robot config: {exc}") from exc
        return RobotConfig.from_dict(raw, str(path))

    @staticmethod
    def from_dict(raw: Any, source: str = "<robot config>") -> RobotConfig:
        if not isinstance(raw, dict) or not raw.get("name"):
            raise RobotConfigError(f"{source}: a robot config is a mapping with at least a 'name'")
        unknown = set(raw) - _TOP_KEYS
        if unknown:
            raise RobotConfigError(f"{source}: unknown keys {sorted(unknown)} (known: {sorted(_TOP_KEYS)})")
        reward = _section(raw, "reward", source)
        _only(reward, {"artifact", "roi_spec", "confirm_success"}, "reward", source)
        confirm = reward.get("confirm_success", False)
        if not isinstance(confirm, bool):
            raise RobotConfigError(f"{source}: reward.confirm_success must be true or false, got {confirm!r}")
        camera, driver = _section(raw, "camera", source), _section(raw, "driver", source)
        camera_topics = {k: camera.pop(k) for k in ("color", "depth", "camera_info") if k in camera}
        driver_topics = {k: driver.pop(k) for k in ("equilibrium_pose", "current_pose", "joint_states",
                                                    "gripper_command") if k in driver}
        success = _section(raw, "success", source)
        success.setdefault("artifact", reward.get("artifact", ""))
        extra = raw.get("extra_nodes") or []
        if not isinstance(extra, list) or not all(isinstance(n, dict) and n.get("name") for n in extra):
            raise RobotConfigError(f"{source}: extra_nodes must be a list of graph node entries (name, module, …)")
        parts = {
            "camera": (CameraSetup, {"topics": _build(CameraTopics, camera_topics, "camera", source), **camera}),
            "driver": (DriverSetup, {"topics": _build(DriverTopics, driver_topics, "driver", source), **driver}),
            "limits": (BridgeLimits, _tuples(_section(raw, "limits", source))),
            "home": (HomeConfig, _tuples(_section(raw, "home", source))),
            "franka_gripper": (FrankaGripperConfig, _section(raw, "franka_gripper", source)),
            "success": (SuccessConfig, success),
            "reset": (ResetSetup, _section(raw, "reset", source)),
        }
        built = {name: _build(cls, values, name, source) for name, (cls, values) in parts.items()}
        try:
            config = RobotConfig(
                name=str(raw["name"]), profile=str(raw.get("profile", "franka_ros2")),
                gripper=str(raw.get("gripper", "")), clock_mode=str(raw.get("clock_mode", "realtime")),
                control_rate_hz=float(raw.get("control_rate_hz", 10.0)),
                base_frame_id=str(raw.get("base_frame_id", "base")), artifact=str(reward.get("artifact", "")),
                roi_spec=str(reward.get("roi_spec", "")), confirm_success=confirm, extra_nodes=tuple(extra),
                source=source, **built)
        except (TypeError, ValueError) as exc:
            raise RobotConfigError(f"{source}: {exc}") from exc
        return config

    def __post_init__(self) -> None:
        try:
            resolve_gripper(self.profile, self.gripper)
            check_clock(self.profile, self.clock_mode)
        except ProfileError as exc:
            raise RobotConfigError(f"{self.source}: {exc}") from None
        if self.clock_mode not in ("realtime", "lockstep"):
            raise RobotConfigError(f"{self.source}: clock_mode must be 'realtime' or 'lockstep', "
                                   f"got {self.clock_mode!r}")
        if not (math.isfinite(self.control_rate_hz) and self.control_rate_hz > 0):
            raise RobotConfigError(f"{self.source}: control_rate_hz must be positive, got {self.control_rate_hz}")
        low, high = self.limits.low, self.limits.workspace_high
        if not all(lo <= p <= hi for lo, p, hi in zip(low, self.home.position, high, strict=True)):
            raise RobotConfigError(f"{self.source}: home.position {tuple(self.home.position)} lies outside the "
                                   f"workspace box {tuple(low)}–{tuple(high)}")

    @property
    def gripper_mode(self) -> str:
        return resolve_gripper(self.profile, self.gripper)

    def expected_topics(self) -> dict[str, tuple[str, float]]:
        """Topic → (ROS type, expected minimum rate in Hz) that must be live on this robot PC."""
        c, d = self.camera.topics, self.driver.topics
        topics = {
            c.color: ("sensor_msgs/msg/Image", self.camera.rate_hz),
            c.depth: ("sensor_msgs/msg/Image", self.camera.rate_hz),
            c.camera_info: ("sensor_msgs/msg/CameraInfo", self.camera.rate_hz),
            d.current_pose: ("geometry_msgs/msg/PoseStamped", self.driver.current_pose_rate_hz),
        }
        topics[d.joint_states] = ("sensor_msgs/msg/JointState", self.driver.joint_states_rate_hz)
        return topics

    def node_parameters(self) -> dict[str, dict[str, Any]]:
        """Parameters of each node of the realtime graph that this file sets (node name → name → value)."""
        camera = {f"camera.{k}": v for k, v in dataclasses.asdict(self.camera.topics).items()}
        driver = {f"driver.{k}": v for k, v in dataclasses.asdict(self.driver.topics).items()}
        bridge = {"profile": self.profile, "gripper": self.gripper, "clock_mode": self.clock_mode,
                  "base_frame_id": self.base_frame_id, **driver,
                  **_flat("limits", self.limits), **_flat("home", self.home),
                  **_flat("franka_gripper", self.franka_gripper)}
        success = _flat("", self.success)
        learner = {"clock_mode": self.clock_mode, "control_rate_hz": self.control_rate_hz,
                   "reset_mode": self.reset.mode, "ready_timeout_s": self.reset.ready_timeout_s,
                   "go_home_timeout_s": self.reset.go_home_timeout_s,
                   "proprio_slop_s": self.driver.pose_stamp_tolerance_s, **driver}
        params = {
            "franka_bridge": bridge, "camera": {"reliability": self.camera.reliability, **camera},
            "success": success, "learner": learner, "reward": {"confirm_success": self.confirm_success},
        }
        if self.artifact:
            params["potential"] = {"artifact": self.artifact}
            params["reward"]["artifact"] = self.artifact
        if self.roi_spec:
            params["roi"] = {"roi_spec": self.roi_spec}
            params["tracker"] = {"roi_spec": self.roi_spec}
        return params

    def apply_to_graph(self, raw_graph: Mapping[str, Any]) -> dict[str, Any]:
        """A graph dict with this robot's extra nodes appended and its parameters set on the nodes present."""
        graph = dict(raw_graph)
        nodes = [dict(n) for n in graph.get("nodes") or []] + [dict(n) for n in self.extra_nodes]
        params = self.node_parameters()
        for node in nodes:
            if node.get("name") in params:
                node["parameters"] = {**(node.get("parameters") or {}), **params[node["name"]]}
        graph["nodes"] = nodes
        return graph


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


def _section(raw: Mapping[str, Any], name: str, source: str) -> dict[str, Any]:
    value = raw.get(name) or {}
    if not isinstance(value, dict):
        raise RobotConfigError(f"{source}: '{name}' must be a mapping, got {type(value).__name__}")
    return dict(value)


def _only(values: Mapping[str, Any], allowed: set[str], section: str, source: str) -> None:
    unknown = set(values) - allowed
    if unknown:
        raise RobotConfigError(f"{source}: {section}: unknown keys {sorted(unknown)} (known: {sorted(allowed)})")


def _tuples(values: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}


def _build(cls: type, values: Mapping[str, Any], section: str, source: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    _only(values, names, section, source)
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise RobotConfigError(f"{source}: {section}: {exc}") from exc


def _flat(prefix: str, obj: Any) -> dict[str, Any]:
    """A dataclass as ROS parameters (``prefix.field``), typed as the node declares them.

    ROS parameters are strictly typed: a YAML ``0`` for a float field, or ``[0.3, 0]``, would be refused
    by the node, so numbers take the type of the field's default (tuples of floats become float lists).
    """
    defaults = type(obj)()
    out = {}
    for f in dataclasses.fields(obj):
        value, default = getattr(obj, f.name), getattr(defaults, f.name)
        if isinstance(default, float) and not isinstance(value, bool):
            value = float(value)
        elif isinstance(value, tuple):
            value = [float(v) for v in value] if default and isinstance(default[0], float) else list(value)
        out[f"{prefix}.{f.name}" if prefix else f.name] = value
    return out
