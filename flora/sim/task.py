"""What every simulated task provides, and helpers the three tasks share.

A task (one file each: ``box_open``, ``peg_insert``, ``bulb_unscrew``) owns its objects: the MJCF
fragment, the per-seed randomisation of their poses, and the ground truth read from the physics
(success, a progress value in [0, 1], the stage, named keypoints, and the privileged state the
scripted policy plans with). The env owns the arm, the camera and the episode loop.

Ground truth is never part of an observation and never feeds a reward: it is reported under
``info["ground_truth"]`` for benchmarks, tests and oracle baselines only.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import mujoco
import numpy as np

from flora.sim.franka import SceneParts
from flora.sim.variants import Variant

# Sites on the gripper reported as keypoints by every task.
GRIPPER_KEYPOINTS = {
    "tcp": "tcp",
    "left_fingertip": "panda0_leftfinger_tip",
    "right_fingertip": "panda0_rightfinger_tip",
}


class Task(abc.ABC):
    """One manipulation task on the Panda's table, for one variant."""

    name: ClassVar[str]
    # Subtask names in order; ``stage`` indexes them, the last one is "done".
    stage_names: ClassVar[tuple[str, ...]]
    max_episode_steps: ClassVar[int]
    # Gripper yaw (radians about z, 0 = fingers closing along world x) of the home pose.
    home_yaw: ClassVar[float] = 0.0
    home_tcp: ClassVar[tuple[float, float, float]] = (0.42, 0.0, 0.30)
    # Whether the task cannot be done without the rotation part of the action.
    needs_rotation: ClassVar[bool] = False
    # Keypoint name -> site name, for the task's objects.
    object_keypoints: ClassVar[dict[str, str]]
    # Keypoints on top surfaces, expected unoccluded by the robot at reset in every variant
    # (the visibility test checks their depth in the image against the truth).
    surface_keypoints: ClassVar[tuple[str, ...]]
    # Each randomised object's training range: name -> ((x, y) centre, (x, y) half widths).
    training_ranges: ClassVar[dict[str, tuple[tuple[float, float], tuple[float, float]]]]

    def __init__(self, variant: Variant) -> None:
        self.variant = variant
        self.model: mujoco.MjModel | None = None
        self._site_ids: dict[str, int] = {}
        # Where this episode put each randomised object (xy), set by ``initialize_episode``.
        self.layout: dict[str, np.ndarray] = {}

    # --- model --------------------------------------------------------------------------------
    @abc.abstractmethod
    def scene_parts(self) -> SceneParts:
        """The task's assets, bodies and constraints for this variant (scale, palette)."""

    def bind(self, model: mujoco.MjModel) -> None:
        """Look up the ids the task reads (called once per compiled model)."""
        self.model = model
        names = {**GRIPPER_KEYPOINTS, **self.object_keypoints}
        self._site_ids = {k: _id(model, mujoco.mjtObj.mjOBJ_SITE, s) for k, s in names.items()}
        self._left_finger = _id(model, mujoco.mjtObj.mjOBJ_BODY, "panda0_leftfinger")
        self._right_finger = _id(model, mujoco.mjtObj.mjOBJ_BODY, "panda0_rightfinger")

    # --- episode ------------------------------------------------------------------------------
    @abc.abstractmethod
    def initialize_episode(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Place the objects for a new episode (the arm is already at home)."""

    def after_control_step(self, data: mujoco.MjData) -> None:
        """Hook run after each control step's physics (e.g. releasing a bulb from its thread)."""
        return None  # most tasks have nothing to update

    # --- ground truth -------------------------------------------------------------------------
    @abc.abstractmethod
    def success(self, data: mujoco.MjData) -> bool:
        """The binary success signal."""

    @abc.abstractmethod
    def progress(self, data: mujoco.MjData) -> float:
        """Task progress in [0, 1]: 1 exactly when successful."""

    @abc.abstractmethod
    def stage(self, data: mujoco.MjData) -> int:
        """Index into ``stage_names`` of the subtask the current state is in."""

    @abc.abstractmethod
    def privileged_state(self, data: mujoco.MjData) -> dict[str, np.ndarray | float | bool]:
        """Named true quantities the scripted (oracle) policy plans with."""

    def keypoints(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """True world positions of the gripper's and the objects' named keypoints."""
        return {k: data.site_xpos[i].copy() for k, i in self._site_ids.items()}

    # --- helpers for subclasses ----------------------------------------------------------------
    def sample_layout(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Positions (xy) of the randomised objects for an episode, recorded in ``self.layout``.

        In the training distribution each is uniform in its training box. With a
        ``position_shift`` each coordinate is ``edge + shift + U(0, 1 cm)`` beyond the box, on a side
        drawn per seed and shared by all objects (they move together, as in the paper's 5x5 and
        10x10 cm shifts).
        """
        shift = self.variant.position_shift
        signs = rng.choice([-1.0, 1.0], size=2) if shift > 0.0 else None
        layout = {}
        for name, (center, half) in self.training_ranges.items():
            c, h = np.asarray(center, dtype=float), np.asarray(half, dtype=float)
            if signs is None:
                layout[name] = c + rng.uniform(-h, h)
            else:
                layout[name] = c + signs * (h + shift + rng.uniform(0.0, 0.01, size=2))
        self.layout = layout
        return layout

    def fingers_touch(self, data: mujoco.MjData, body_ids: set[int]) -> tuple[bool, bool]:
        """Whether the left and the right finger are in contact with any of ``body_ids``."""
        n = data.ncon
        if n == 0:
            return False, False
        bodies = self.model.geom_bodyid
        left = right = False
        # A plain loop: a few dozen contacts at most, where numpy's set ops cost more than they save.
        for b1, b2 in zip(
            bodies[data.contact.geom1[:n]].tolist(), bodies[data.contact.geom2[:n]].tolist(), strict=True
        ):
            if b1 in body_ids:
                other = b2
            elif b2 in body_ids:
                other = b1
            else:
                continue
            left = left or other == self._left_finger
            right = right or other == self._right_finger
        return left, right

    def grasped(self, data: mujoco.MjData, body_ids: set[int]) -> bool:
        """Both fingers touch the object: a grasp (a one-finger push is not)."""
        left, right = self.fingers_touch(data, body_ids)
        return left and right

    def site(self, data: mujoco.MjData, key: str) -> np.ndarray:
        """World position of a keypoint site."""
        return data.site_xpos[self._site_ids[key]]


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise KeyError(f"model has no {kind.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return i


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about world z."""
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def fmt(values: np.ndarray | tuple[float, ...] | list[float]) -> str:
    """Numbers as an MJCF attribute string."""
    return " ".join(f"{float(v):.6g}" for v in values)
