"""``flora doctor``'s checks of a robot PC, in plain words (ROS-free: the live probe lives in flora_nodes).

Each check gives one :class:`Check`: OK, WARN (works, but probably not what you want) or FAIL (the
loop will not run, or will run unsafely). The checks take plain data — environment variables, a
:class:`~flora.robot.config.RobotConfig`, what a probe measured on the live ROS graph — so they are
tested without a robot, and the command only gathers that data.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flora.robot.config import RobotConfig

OK, WARN, FAIL = "OK", "WARN", "FAIL"
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")
# Above these a limit is legal but unusual for learning on a real arm: say so.
STEP_TRANSLATION_WARN_M = 0.05
STEP_ROTATION_WARN_RAD = 0.5
SPEED_WARN_M_S = 1.0
WATCHDOG_WARN_S = 0.5
BOX_SIDE_WARN_M = 1.5
RATE_WARN_FRACTION = 0.8  # measured below 80 % of the expected rate: WARN


@dataclass(frozen=True)
class Check:
    name: str
    level: str
    message: str

    def line(self) -> str:
        return f"{self.level:<4}  {self.name}: {self.message}"


@dataclass
class TopicSample:
    """What a probe saw of one topic during its window."""

    topic: str
    type_name: str
    advertised_types: tuple[str, ...] = ()  # types the live graph offers on this name (empty: no publisher)
    stamps_s: list[float] = field(default_factory=list)  # arrival times (monotonic seconds)
    window_s: float = 0.0
    last: Mapping[str, Any] | None = None  # a few fields of the last message (sizes, K, encoding)

    @property
    def rate_hz(self) -> float:
        if len(self.stamps_s) >= 2:
            return (len(self.stamps_s) - 1) / max(self.stamps_s[-1] - self.stamps_s[0], 1e-9)
        return 0.0


def worst(checks: Iterable[Check]) -> str:
    levels = [c.level for c in checks]
    return FAIL if FAIL in levels else WARN if WARN in levels else OK


def exit_code(checks: Iterable[Check]) -> int:
    """0 when nothing failed (warnings allowed), 1 otherwise."""
    return 1 if worst(checks) == FAIL else 0


# --- environment ---------------------------------------------------------------------------------
def check_environment(env: Mapping[str, str]) -> list[Check]:
    checks = []
    discovery = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    if discovery is None:
        checks.append(Check("discovery range", WARN, "ROS_AUTOMATIC_DISCOVERY_RANGE is unset, so DDS discovers the "
                            "whole subnet; export LOCALHOST when the arm's driver, the camera and FLORA share this "
                            "PC, SUBNET when a driver runs on another machine"))
    elif discovery not in DISCOVERY_RANGES:
        checks.append(Check("discovery range", FAIL, f"ROS_AUTOMATIC_DISCOVERY_RANGE={discovery!r} is not one of "
                            f"{', '.join(DISCOVERY_RANGES)}"))
    elif discovery == "OFF":
        checks.append(Check("discovery range", FAIL, "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: nodes will not find each "
                            "other; use LOCALHOST (one PC) or SUBNET"))
    else:
        checks.append(Check("discovery range", OK, f"ROS_AUTOMATIC_DISCOVERY_RANGE={discovery}"))
    if "ROS_LOCALHOST_ONLY" in env:
        checks.append(Check("discovery range", WARN, "ROS_LOCALHOST_ONLY is deprecated in Jazzy; unset it and use "
                            "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"))
    domain = env.get("ROS_DOMAIN_ID")
    if domain is None or domain == "":
        checks.append(Check("domain id", WARN, "ROS_DOMAIN_ID is unset (0, everyone's default): pick one for this "
                            "cell and use it in every terminal, the drivers' included"))
    elif not domain.isdigit() or not 0 <= int(domain) <= 232:
        checks.append(Check("domain id", FAIL, f"ROS_DOMAIN_ID={domain!r} is not an integer in 0..232"))
    else:
        checks.append(Check("domain id", OK, f"ROS_DOMAIN_ID={domain} (every terminal and driver must use the same)"))
    rmw = env.get("RMW_IMPLEMENTATION")
    checks.append(Check("rmw", OK, f"RMW_IMPLEMENTATION={rmw}" if rmw else
                        "RMW_IMPLEMENTATION unset: rmw_fastrtps_cpp, the Jazzy default (the drivers must match)"))
    profile = env.get("FASTRTPS_DEFAULT_PROFILES_FILE")
    if profile and not Path(profile).is_file():
        checks.append(Check("rmw", FAIL, f"FASTRTPS_DEFAULT_PROFILES_FILE={profile} does not exist"))
    return checks


def check_shared_memory(stale_count: int, stale_bytes: int) -> Check:
    """Fast DDS segments in /dev/shm that killed processes left (``launch_scripts.fastdds_shm``): memory
    nothing uses until they are removed."""
    if stale_count == 0:
        return Check("shared memory", OK, "no stale Fast DDS segments in /dev/shm")
    return Check("shared memory", WARN, f"{stale_count} Fast DDS segments in /dev/shm ({stale_bytes / 1e6:.0f} MB of "
                 "memory) belong to processes that died without removing them; free them with "
                 "`python -m launch_scripts.fastdds_shm` (the launcher also does on each stop)")


def check_imports(modules: Mapping[str, str], importer: Callable[[str], Any]) -> list[Check]:
    """``modules``: import name → what to do when it is missing; ``importer`` is importlib.import_module."""
    checks = []
    for name, remedy in modules.items():
        try:
            importer(name)
        except Exception as exc:  # any failure to import is the finding
            checks.append(Check(f"import {name}", FAIL, f"{type(exc).__name__}: {exc}; {remedy}"))
        else:
            checks.append(Check(f"import {name}", OK, "imports"))
    return checks


def check_franka_msgs(config: RobotConfig, find_spec: Callable[[str], Any] = importlib.util.find_spec) -> list[Check]:
    if config.profile != "franka_ros2":
        return []
    found = find_spec("franka_msgs") is not None
    if config.gripper_mode == "franka_action":
        return [Check("franka_msgs", OK if found else FAIL, "found (the gripper goes through franka_gripper's actions)"
                      if found else "not importable, and gripper: franka_action needs it: install franka_ros2 and "
                      "source its workspace (source <ws>/install/setup.bash), or set gripper: none")]
    return [Check("franka_msgs", OK, "not needed (gripper: none)" + ("" if found else "; not installed"))]


# --- limits --------------------------------------------------------------------------------------
def check_limits(config: RobotConfig) -> list[Check]:
    """The config already refused what the bridge would refuse; here: what is legal but suspicious."""
    lim, checks = config.limits, []
    low, high = lim.low, np.asarray(lim.workspace_high)
    sides = high - low
    box = f"{_fmt(low)}–{_fmt(high)} m, {sides[0] * 100:.0f} × {sides[1] * 100:.0f} × {sides[2] * 100:.0f} cm"
    if np.any(sides > BOX_SIDE_WARN_M):
        checks.append(Check("workspace box", WARN, f"{box}: a side over {BOX_SIDE_WARN_M} m is larger than an arm "
                            "reaches; is it in metres?"))
    else:
        checks.append(Check("workspace box", OK, f"{box}, non-empty"))
    floor = lim.table_height + lim.table_clearance
    if lim.workspace_low[2] < floor:
        checks.append(Check("table", OK, f"box bottom {lim.workspace_low[2]} m raised to the table + clearance "
                            f"{floor:.3f} m"))
    else:
        checks.append(Check("table", OK, f"box bottom {lim.workspace_low[2]} m is above the table + clearance "
                            f"{floor:.3f} m"))
    if lim.table_clearance == 0 and config.profile == "franka_ros2":
        checks.append(Check("table", WARN, "table_clearance is 0 on a real arm: the TCP may be commanded onto the "
                            "table (fingertips reach below the TCP)"))
    for name, value, limit, unit in (
        ("max_step_translation", lim.max_step_translation, STEP_TRANSLATION_WARN_M, "m"),
        ("max_step_rotation", lim.max_step_rotation, STEP_ROTATION_WARN_RAD, "rad"),
        ("max_translation_speed", lim.max_translation_speed, SPEED_WARN_M_S, "m/s"),
        ("watchdog_timeout_s", lim.watchdog_timeout_s, WATCHDOG_WARN_S, "s"),
    ):
        if value > limit:
            checks.append(Check(name, WARN, f"{value} {unit} is large (above {limit} {unit}); fine in simulation, "
                                "risky on an arm"))
        else:
            checks.append(Check(name, OK, f"{value} {unit}"))
    return checks


# --- reward artifact -----------------------------------------------------------------------------
def check_success_confirmation(config: RobotConfig) -> Check:
    """A classifier's false positives become reward unless the program's stage must confirm them."""
    if config.success.source != "classifier" or config.confirm_success:
        runs = (f", over {config.success.classifier_frames} classifier output(s) in a row"
                if config.success.source == "classifier" else "")
        return Check("success confirmation", OK, f"success source {config.success.source!r}{runs}, "
                     f"confirmed by the program's last stage: {'yes' if config.confirm_success else 'no'}")
    return Check("success confirmation", WARN, "success.source is 'classifier' and reward.confirm_success is false: "
                 "a classifier trained on a few demos is fooled by RL within minutes (README, 'On the robot'); "
                 "set reward.confirm_success: true")


def check_reward(config: RobotConfig, artifact_path: str | None = None) -> list[Check]:
    path = artifact_path if artifact_path is not None else config.artifact
    if not path:
        return [Check("reward artifact", WARN, "none set in the config (reward.artifact); pass it at launch with "
                      "--set potential.artifact=... --set reward.artifact=...")]
    from flora.artifact import ArtifactError, RewardArtifact
    from flora.reward import EpisodePotential

    try:
        artifact = RewardArtifact.load(path)
    except (ArtifactError, OSError) as exc:
        return [Check("reward artifact", FAIL, f"cannot load: {exc}")]
    checks = [Check("reward artifact", OK, f"{path}: program {artifact.program.name!r}, K = "
                    f"{artifact.shaping_config().num_milestones}, φ_max = {artifact.shaping_config().phi_max}")]
    names = list((artifact.roi_spec or {}).get("names") or [])
    if not names:
        return [*checks, Check("reward program", WARN, "the artifact names no RoIs; program not evaluated")]
    try:
        potential = EpisodePotential(artifact)
        first = potential.start(_synthetic_flow(names, 0.0))
        later = potential(_synthetic_flow(names, 0.02))
    except Exception as exc:  # a program that cannot even be run is the finding
        return [*checks, Check("reward program", FAIL, f"does not run: {type(exc).__name__}: {exc}")]
    bad = [v for v in (first, later) if not v.valid or not math.isfinite(v.potential)]
    if bad:
        checks.append(Check("reward program", WARN, f"ran, but on a synthetic frame: {bad[0].error or 'not finite'}"))
    else:
        checks.append(Check("reward program", OK, f"evaluates on a synthetic frame of RoIs {names} "
                            f"(φ = {later.potential:.3f}, stage {later.stage})"))
    if config.roi_spec and not Path(config.roi_spec).is_file():
        checks.append(Check("roi spec", FAIL, f"{config.roi_spec} does not exist"))
    return checks


def _synthetic_flow(names: list[str], shift: float):
    from flora.flow.motion_flow import MotionFlow

    rng = np.random.default_rng(0)
    blocks = [np.array([0.1 * i + (shift if i == 0 else 0.0), 0.0, 0.05]) + 0.01 * rng.standard_normal((8, 3))
              for i in range(len(names))]
    points = np.concatenate(blocks)
    return MotionFlow(tuple(names), np.full(len(names), 8), points, np.ones(len(points), bool))


# --- the live graph ------------------------------------------------------------------------------
def check_topics(config: RobotConfig, samples: Mapping[str, TopicSample]) -> list[Check]:
    checks = []
    for topic, (type_name, expected_hz) in config.expected_topics().items():
        sample = samples.get(topic)
        if sample is None or not sample.advertised_types:
            checks.append(Check(f"topic {topic}", FAIL, f"nobody publishes it (expected {type_name} at "
                                f"{expected_hz:g} Hz); is the driver running, on this ROS_DOMAIN_ID?"))
            continue
        if type_name not in sample.advertised_types:
            checks.append(Check(f"topic {topic}", FAIL, f"published as {', '.join(sample.advertised_types)}, "
                                f"expected {type_name}"))
            continue
        rate = sample.rate_hz
        if not sample.stamps_s:
            checks.append(Check(f"topic {topic}", FAIL, f"advertised but no message in {sample.window_s:.1f} s "
                                "(QoS mismatch, or the driver is stalled)"))
        elif rate < RATE_WARN_FRACTION * expected_hz:
            checks.append(Check(f"topic {topic}", WARN, f"{rate:.1f} Hz, expected {expected_hz:g} Hz"))
        else:
            checks.append(Check(f"topic {topic}", OK, f"{rate:.1f} Hz (expected {expected_hz:g})"))
    return checks


def check_camera(config: RobotConfig, samples: Mapping[str, TopicSample]) -> list[Check]:
    info = samples.get(config.camera.topics.camera_info)
    if info is None or info.last is None:
        return [Check("camera intrinsics", FAIL, f"no camera_info received on {config.camera.topics.camera_info}")]
    k = [float(v) for v in info.last.get("k", ())]
    width, height = int(info.last.get("width", 0)), int(info.last.get("height", 0))
    problems = []
    if len(k) != 9:
        problems.append(f"K has {len(k)} values, not 9")
    else:
        fx, fy, cx, cy = k[0], k[4], k[2], k[5]
        if not (fx > 0 and fy > 0):
            problems.append(f"fx = {fx}, fy = {fy}: both must be positive (the camera is not calibrated)")
        if width <= 0 or height <= 0:
            problems.append(f"image size {width}×{height} in camera_info")
        elif not (0 < cx < width and 0 < cy < height):
            problems.append(f"principal point ({cx:.1f}, {cy:.1f}) lies outside the {width}×{height} image")
        elif fx > 0 and fy > 0 and not 0.5 < fx / fy < 2.0:
            problems.append(f"fx / fy = {fx / fy:.2f}: pixels that far from square suggest a wrong calibration")
    for role, topic in (("colour", config.camera.topics.color), ("depth", config.camera.topics.depth)):
        image = samples.get(topic)
        if image is not None and image.last is not None:
            size = (int(image.last.get("width", 0)), int(image.last.get("height", 0)))
            if size != (width, height):
                problems.append(f"{role} images are {size[0]}×{size[1]} but camera_info says {width}×{height} "
                                "(is depth aligned to colour?)")
    if problems:
        return [Check("camera intrinsics", FAIL, "; ".join(problems))]
    return [Check("camera intrinsics", OK, f"fx {k[0]:.1f}, fy {k[4]:.1f}, cx {k[2]:.1f}, cy {k[5]:.1f} for "
                  f"{width}×{height}, matching the images")]


def _fmt(v: Iterable[float]) -> str:
    return "(" + ", ".join(f"{float(x):.2f}" for x in v) + ")"
