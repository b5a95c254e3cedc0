"""The simulated arm behind the same driver interface as the real one.

franka_ros2's Cartesian impedance controller takes an absolute end-effector target (the
"equilibrium pose") and a gripper command, and publishes the measured pose. :class:`SimArmDriver`
offers exactly that on a :class:`flora.sim.FrankaTaskEnv`: the latest target is tracked by the
env's Cartesian controller one 10 Hz control step at a time (at most the controller's per-step
limits), and with no target the arm holds. The ROS node ``sim_franka`` is a thin shell around it,
so lockstep tests, benchmarks and the node run the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from flora.robot.safety import Pose


@dataclass(frozen=True)
class SimStep:
    obs: dict[str, np.ndarray]
    info: dict[str, Any]
    success: bool
    terminated: bool
    truncated: bool
    step: int


def measured_pose(obs: dict[str, np.ndarray]) -> Pose:
    """The TCP pose of an env observation (its quaternion is w, x, y, z; poses here are x, y, z, w)."""
    w, x, y, z = (float(v) for v in obs["ee_quat"])
    return Pose.of(obs["ee_pos"], (x, y, z, w))


class SimArmDriver:
    """Absolute targets and gripper commands in, one control step out."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self._target: Pose | None = None
        self._gripper = 0.0
        self.last: SimStep | None = None

    def reset(self, seed: int | None, variant: str | None = None) -> SimStep:
        options = {"variant": variant} if variant else None
        obs, info = self.env.reset(seed=seed, options=options)
        self._target = None
        self._gripper = 0.0
        self.last = SimStep(obs, info, bool(info["success"]), False, False, 0)
        return self.last

    def set_target(self, position: object, quaternion_xyzw: object) -> None:
        self._target = Pose.of(position, quaternion_xyzw)

    def set_gripper(self, command: float) -> None:
        """0 open … 1 closed; values outside are clipped."""
        if not np.isfinite(command):
            raise ValueError(f"gripper command is not finite: {command}")
        self._gripper = float(np.clip(command, 0.0, 1.0))

    def measured(self) -> Pose:
        if self.last is None:
            raise RuntimeError("reset the driver before reading the pose")
        return measured_pose(self.last.obs)

    def step(self) -> SimStep:
        """Advance one control step towards the target (holding when there is none)."""
        if self.last is None:
            raise RuntimeError("reset the driver before stepping")
        if self._target is None:
            obs, _, terminated, truncated, info = self.env.hold()
        else:
            obs, _, terminated, truncated, info = self.env.step(self._action())
        self.last = SimStep(obs, info, bool(info["success"]), bool(terminated), bool(truncated), int(info["step"]))
        return self.last

    def _action(self) -> np.ndarray:
        """The env's normalised action that moves its controller target onto ours (clipped by the env)."""
        controller, limits = self.env.controller, self.env.config.limits
        translation = (self._target.position - controller.target_pos) / limits.max_translation
        parts = [translation]
        if self.env.rotation:
            current = Rotation.from_matrix(controller.target_rot)
            turn = (Rotation.from_quat(self._target.quaternion) * current.inv()).as_rotvec()
            parts.append(turn / limits.max_rotation)
        parts.append([2.0 * self._gripper - 1.0])  # env: -1 open, +1 closed
        return np.clip(np.concatenate(parts), -1.0, 1.0)
