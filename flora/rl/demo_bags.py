"""Demonstration bags → RLPD's demo buffer, relabelled with the learned reward.

Per bag: the flows come from the same loader `flora learn` uses (the bag's ``/flora/flow`` or the
Flow-Generator on its camera topics), the proprioception (pose + gripper width) and the executed
actions from the bag's driver and ``/flora/action`` topics at the same frame stamps, the
potentials from the artifact's program (:class:`flora.reward.EpisodePotential`) and the rewards
from PBRS-MS (:meth:`flora.rl.demos.DemoEpisode.relabelled`) — the online learner's exact
observation and reward, so demo and online transitions mean the same thing.

:func:`read_demo_bags` returns the per-frame pieces (observations, actions, learned potentials,
success, and the sim's ground-truth progress when the bag has it) so a benchmark can relabel the
very same transitions with another reward (bench/rl_sim.py: sparse, privileged dense);
:func:`demo_episodes` is the learned-reward relabelling the learner node uses.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flora.artifact import RewardArtifact
from flora.rl.actions import to_normalised
from flora.rl.demos import DemoEpisode
from flora.rl.observation import build_observation

log = logging.getLogger(__name__)

__all__ = ["DemoRecord", "demo_episodes", "read_demo_bags"]


@dataclass(frozen=True)
class DemoRecord:
    """One demonstration bag, frame by frame, before any reward is attached."""

    bag: Path
    observations: np.ndarray
    """(T, obs_dim): the learner's observation of every frame."""
    actions: np.ndarray
    """(T - 1, act_dim) in [-1, 1]: the command executed after each frame but the last."""
    potentials: np.ndarray
    """(T,): the artifact's φ(o_t, o_0) of every frame."""
    successes: np.ndarray
    """(T,) bool: the sparse success signal of every frame."""
    oracle_progress: np.ndarray | None
    """(T,) the sim's ground-truth progress in [0, 1] (ORACLE ONLY); None outside the sim."""
    stamps_ns: np.ndarray | None = None
    """(T,) the frames' header stamps (to find a frame's camera image in the bag)."""
    stages: np.ndarray | None = None
    """(T,) the artifact's stage of every frame (the program's second return value)."""

    @property
    def terminated(self) -> bool:
        """Whether the demo ended in success (its last transition is terminal)."""
        return bool(self.successes[-1])


def _proprio_and_actions(path: Path) -> tuple[dict[int, np.ndarray], dict[int, float], dict[int, tuple]]:
    from flora.bags import BagReader
    from flora.robot.topics import DriverTopics, FloraTopics
    from flora_msgs_py import convert, sensors

    driver, topics = DriverTopics(), FloraTopics()
    poses: dict[int, np.ndarray] = {}
    widths: dict[int, float] = {}
    actions: dict[int, tuple] = {}
    for m in BagReader(path).messages([driver.current_pose, driver.joint_states, topics.action]):
        if m.topic == driver.current_pose:
            position, quaternion = sensors.pose_from_msg(m.msg)
            poses[m.stamp_ns] = np.concatenate([position, quaternion])
        elif m.topic == driver.joint_states and "gripper_width" in m.msg.name:
            widths[m.stamp_ns] = float(m.msg.position[list(m.msg.name).index("gripper_width")])
        elif m.topic == topics.action:
            actions[m.stamp_ns] = convert.action_from_msg(m.msg)
    return poses, widths, actions


def read_demo_bags(
    bags: Sequence[str | Path], artifact: RewardArtifact, task_spec: str, roi_spec: str | None,
    roi_names: Sequence[str], translation_scale: float, rotation_scale: float, rotation: bool,
) -> list[DemoRecord]:
    """One :class:`DemoRecord` per usable bag; ValueError naming a broken one.

    Skipped with a warning, as ``flora learn`` skips them: a bag with no action, and one whose flow cannot be
    made (e.g. an RoI that does not relocate on its first frame). ValueError when no bag is left.
    """
    from flora.flow.roi import RoiSpec
    from flora.learning.dataset import DatasetError, load_demo
    from flora.learning.task_spec import TaskSpec
    from flora.reward import EpisodePotential

    spec = TaskSpec.builtin(task_spec) if not Path(task_spec).is_file() else TaskSpec.load(task_spec)
    rois = RoiSpec.load(roi_spec) if roi_spec else None
    out = []
    for bag in map(Path, bags):
        try:
            demo = load_demo(bag, spec, rois)
        except DatasetError as exc:
            log.warning("skipping demo %s: %s", bag.name, exc)
            continue
        poses, widths, actions = _proprio_and_actions(bag)
        potential = EpisodePotential(artifact)
        observations, potentials, stages, acts = [], [], [], []
        for t, (stamp, flow) in enumerate(zip(demo.stamps_ns, demo.flows, strict=True)):
            stamp = int(stamp)
            if stamp not in poses:
                raise ValueError(f"{bag}: no end-effector pose at frame {t} (stamp {stamp})")
            proprio = np.concatenate([poses[stamp], [widths.get(stamp, 0.0)]])
            observations.append(build_observation(proprio, flow, roi_names, demo.flows[0]))
            value = potential.start(flow) if t == 0 else potential(flow)
            potentials.append(value.potential)
            stages.append(value.stage)
            if t + 1 < demo.length:
                if stamp not in actions:
                    raise ValueError(f"{bag}: no action answering frame {t} (stamp {stamp})")
                delta, gripper = actions[stamp]
                acts.append(to_normalised(delta, gripper, translation_scale, rotation_scale, rotation))
        if len(acts) == 0:
            continue
        out.append(DemoRecord(bag, np.array(observations), np.array(acts), np.array(potentials, float),
                              np.asarray(demo.successes, bool), demo.oracle_progress,
                              np.asarray(demo.stamps_ns, np.int64), np.array(stages, np.int64)))
    if bags and not out:
        raise ValueError(f"none of the {len(bags)} demo bags is usable (see the warnings above)")
    return out


def demo_episodes(
    bags: Sequence[str | Path], artifact: RewardArtifact, task_spec: str, roi_spec: str | None,
    roi_names: Sequence[str], translation_scale: float, rotation_scale: float, rotation: bool,
) -> list[DemoEpisode]:
    """One :class:`DemoEpisode` per usable bag, relabelled with the artifact's PBRS-MS reward."""
    records = read_demo_bags(bags, artifact, task_spec, roi_spec, roi_names, translation_scale, rotation_scale,
                             rotation)
    return [DemoEpisode.relabelled(r.observations, r.actions, r.potentials, artifact.shaping_config(), r.terminated,
                                   env_rewards=r.successes[1:].astype(float)) for r in records]
