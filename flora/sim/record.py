"""Recording simulated episodes as MCAP bags, and the per-frame messages the sim node publishes.

:func:`sim_frame_messages` is the single definition of what one simulated frame puts on the
wire (RealSense-style camera topics, joint states, end-effector pose, success, ground truth):
the ``sim_franka`` node publishes exactly these, and :func:`record_episodes` writes exactly these
to bags, so a recorded episode and a live one look the same to every consumer.

One bag per episode, ``<task>_<variant>_<policy>_seed<seed>.mcap``, with the camera topics, joint
states, EE pose, the executed actions (``/flora/action``, metres and radians, see
:func:`executed_action`), success, episode
events (START/END) and ground truth under ``/sim/ground_truth/``; a metadata record
``flora.episode`` holds task, variant, seed, policy, success, steps and the camera intrinsics.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flora.robot.topics import CameraTopics, DriverTopics, FloraTopics
from flora_msgs_py import convert, sensors

NS_PER_S = 1_000_000_000
POLICY_KINDS = {"scripted": "scripted", "noisy": "partial", "partial": "partial", "random": "random"}
CAMERA_FRAME = "camera_color_optical_frame"
BASE_FRAME = "base"
ACTIONS_FORMAT = "target_minus_measured"
"""``flora.episode`` metadata ``actions``: what ``/flora/action`` holds (:func:`executed_action`). Bags recorded
before it held the env's own delta (relative to the controller's target) and carry no such key."""


@dataclass(frozen=True)
class Topics:
    camera: CameraTopics = field(default_factory=CameraTopics)
    driver: DriverTopics = field(default_factory=DriverTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)


def sim_frame_messages(
    obs: dict[str, np.ndarray], info: dict[str, Any], env: Any, stamp_ns: int, episode: int, step: int,
    topics: Topics | None = None,
) -> Iterator[tuple[str, str, dict]]:
    """(topic, type, fields) for everything one simulated frame publishes."""
    t = topics or Topics()
    yield t.camera.color, "sensor_msgs/msg/Image", sensors.rgb_image_fields(obs["rgb"], stamp_ns, CAMERA_FRAME)
    yield t.camera.depth, "sensor_msgs/msg/Image", sensors.depth_image_fields(obs["depth"], stamp_ns, CAMERA_FRAME)
    yield t.camera.camera_info, "sensor_msgs/msg/CameraInfo", sensors.camera_info_fields(
        env.camera_intrinsics(), stamp_ns, CAMERA_FRAME)
    joint_names = [f"joint{i + 1}" for i in range(len(obs["joint_pos"]))] + ["gripper_width"]
    positions = [*np.asarray(obs["joint_pos"], float).tolist(), float(obs["gripper_width"][0])]
    yield t.driver.joint_states, "sensor_msgs/msg/JointState", sensors.joint_state_fields(
        joint_names, positions, stamp_ns)
    w, x, y, z = (float(v) for v in obs["ee_quat"])  # the env's quaternions are w-first
    yield t.driver.current_pose, "geometry_msgs/msg/PoseStamped", sensors.pose_stamped_fields(
        obs["ee_pos"], (x, y, z, w), stamp_ns, BASE_FRAME)
    success = bool(info["success"])
    yield t.flora.success, "flora_msgs/msg/SuccessSignal", convert.success_signal_fields(
        success, "sim", stamp_ns, episode, step)
    truth = info["ground_truth"]
    yield t.flora.ground_truth, "flora_msgs/msg/SimGroundTruth", convert.sim_ground_truth_fields(
        truth["keypoints"], truth["progress"], truth["stage"], truth["stage_name"], success, stamp_ns, episode, step)


def executed_action(env: Any, measured_before: dict[str, np.ndarray], action: np.ndarray) -> tuple[np.ndarray, float]:
    """The step's action as the bridge would have to send it: (new target − measured pose, gripper in [0, 1]).

    The env moves its controller's *target* by the action, and the target leads the arm; the bridge
    (``franka_bridge``, :class:`flora.robot.safety.SafetyFilter`) sets target = *measured* pose + delta.
    Recording the env's own delta would tell the demo buffer that a command moved the arm ~1.8 cm when
    the same command moves it ~1.2 cm online; recording target − measured makes a demo's action the one
    that reproduces its motion through the bridge. Call after ``env.step`` with the observation before it.
    """
    from scipy.spatial.transform import Rotation

    controller = env.controller
    delta = [np.asarray(controller.target_pos, float) - np.asarray(measured_before["ee_pos"], float)]
    if env.rotation:
        w, x, y, z = (float(v) for v in measured_before["ee_quat"])
        measured = Rotation.from_quat((x, y, z, w))
        delta.append((Rotation.from_matrix(controller.target_rot) * measured.inv()).as_rotvec())
    gripper = float((np.clip(float(np.asarray(action, float)[-1]), -1.0, 1.0) + 1.0) / 2.0)
    return np.concatenate(delta), gripper


@dataclass
class RecordSummary:
    episodes: int = 0
    successes: int = 0
    bags: list[Path] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)


def record_episode(env: Any, policy: Any, path: Path, seed: int, episode: int, policy_name: str,
                   start_ns: int = NS_PER_S) -> tuple[bool, int]:
    """Run one episode and write it to ``path``; returns (success, steps)."""
    from flora.bags import BagWriter

    step_ns = int(NS_PER_S / env.config.control_hz)
    obs, info = env.reset(seed=seed)
    task, variant = info["task"], info["variant"]
    topics = Topics()
    success, step, stamp = False, 0, start_ns
    terminated = truncated = False
    with BagWriter(path) as bag:
        bag.write(topics.flora.episode_event, "flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_START, episode, stamp, task=task, variant=variant, seed=seed), stamp)
        while True:
            for topic, type_name, fields in sim_frame_messages(obs, info, env, stamp, episode, step, topics):
                bag.write(topic, type_name, fields, stamp)
            if terminated or truncated:
                break
            action = policy.act(obs, info)
            before = obs
            obs, _, terminated, truncated, info = env.step(action)
            delta, gripper = executed_action(env, before, action)
            bag.write(topics.flora.action, "flora_msgs/msg/Action",
                      convert.action_fields(delta, gripper, stamp, episode, step + 1), stamp)
            success = success or bool(info["success"])
            step += 1
            stamp += step_ns
        bag.write(topics.flora.episode_event, "flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_END, episode, stamp, task=task, variant=variant, seed=seed, success=success), stamp)
        intrinsics = env.camera_intrinsics()
        bag.add_metadata("flora.episode", {
            "task": task, "variant": variant, "seed": str(seed), "policy": policy_name, "success": str(success),
            "steps": str(step), "control_hz": str(env.config.control_hz), "actions": ACTIONS_FORMAT,
            "camera_intrinsics": json.dumps({k: getattr(intrinsics, k) for k in
                                             ("width", "height", "fx", "fy", "cx", "cy")}),
        })
    return success, step


def record_episodes(task: str, variant: str, episodes: int, seed: int, out_dir: str | Path,
                    policy: str = "scripted", image_size: int = 224, noise: float = 0.0,
                    progress: bool = True) -> RecordSummary:
    """Record ``episodes`` episodes with seeds ``seed, seed + 1, …`` into ``out_dir``."""
    from tqdm import tqdm

    from flora.sim import make_env
    from flora.sim.scripted import make_policy

    if policy not in POLICY_KINDS:
        raise ValueError(f"unknown policy {policy!r}; known: {', '.join(POLICY_KINDS)}")
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(task, variant, image_size=image_size)
    summary = RecordSummary()
    bar = tqdm(range(episodes), desc=f"recording {task}/{variant} ({policy})", unit="episode", disable=not progress)
    try:
        for i in bar:
            episode_seed = seed + i
            actor = make_policy(POLICY_KINDS[policy], env, seed=episode_seed, noise=noise)
            path = out / f"{task}_{variant}_{policy}_seed{episode_seed:04d}.mcap"
            ok, steps = record_episode(env, actor, path, episode_seed, i + 1, policy)
            summary.episodes += 1
            summary.successes += int(ok)
            summary.bags.append(path)
            summary.steps.append(steps)
            bar.set_postfix(successes=f"{summary.successes}/{summary.episodes}")
    finally:
        env.close()
    return summary


def record_cached(task: str, variant: str, policy: str, seed: int, out: Path, image_size: int,
                  envs: dict[str, Any]) -> Path:
    """``out/<task>_<variant>_<policy>_seed<seed>.mcap``, recorded unless it is there (the benches' shared cache).

    ``envs`` keeps one env per variant between calls (making one costs more than an episode). The bag
    is written under a temporary name and renamed, so an interrupted run leaves no half bag behind."""
    from flora.sim import make_env
    from flora.sim.scripted import make_policy

    path = out / f"{task}_{variant}_{policy}_seed{seed:04d}.mcap"
    if path.is_file():
        return path
    if variant not in envs:
        envs[variant] = make_env(task, variant, image_size=image_size)
    env = envs[variant]
    out.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part")
    record_episode(env, make_policy(POLICY_KINDS[policy], env, seed=seed), tmp, seed, 1, policy)
    tmp.replace(path)
    return path
