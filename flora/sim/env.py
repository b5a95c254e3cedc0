"""The gymnasium env: the Panda on its table, one task, one fixed RGB-D camera, 10 Hz control.

Action (``[-1, 1]`` per entry, clipped): ``[dx, dy, dz, gripper]``, or with rotation
``[dx, dy, dz, drx, dry, drz, gripper]``. Translations and rotations (world frame, rotation
vector) are scaled by ``ControllerLimits.max_translation`` / ``max_rotation`` per control step;
``gripper`` sets the finger target linearly, -1 fully open (8 cm), +1 closed (squeezing).

Observation (a dict): ``ee_pos`` (3, TCP position, m), ``ee_quat`` (4, TCP orientation w x y z),
``gripper_width`` (1, m), ``joint_pos`` (7, rad), and when rendering ``rgb`` (H, W, 3) uint8 and
``depth`` (H, W) float32 metres. Reward is the sparse success signal (1.0 on success steps); FLORA
shapes it. ``info`` holds ``success`` and, for benchmarks, tests and oracles only,
``ground_truth`` = ``{"keypoints": {name: xyz}, "progress": float, "stage": int (the furthest
stage reached this episode), "stage_now": int, "stage_name": str, "layout": {object: xy at reset},
"state": {...privileged quantities the scripted policies plan with}}``.

Bad input never moves the arm: an unknown task or variant, or a malformed action (wrong length,
NaN/inf, not numbers), raises ``ValueError`` naming the problem before anything changes, so the
servos keep holding the last set-points; ``hold()`` advances time with the arm held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from flora.sim.camera import CameraSpec, Intrinsics, RgbdRenderer, camera_pose
from flora.sim.franka import (
    CAMERA_NAME,
    MAX_FINGER,
    CartesianController,
    ControllerLimits,
    downward_rotation,
    scene_xml,
)
from flora.sim.task import Task
from flora.sim.variants import Variant, get_variant

# A comfortable, collision-free arm posture the home-pose IK starts from.
_HOME_SEED = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 0.3, 0.0])
_SETTLE_SUBSTEPS = 100  # physics steps after placing objects, before the first observation


@dataclass(frozen=True)
class SimConfig:
    """Everything about a sim env besides its task, variant and image size."""

    render_rgb: bool = True  # render the colour image each control step
    render_depth: bool = True  # render the depth image (same pass as colour: nearly free with it)
    rotation: bool | None = None  # include drx, dry, drz in the action; None = the task's need
    control_hz: float = 10.0  # control steps per simulated second (SERL's rate on the real arm)
    physics_timestep: float = 0.002  # seconds per MuJoCo step
    max_episode_steps: int | None = None  # time limit in control steps; None = the task's
    terminate_on_success: bool = True  # end the episode at the first successful step
    camera: CameraSpec = field(default_factory=CameraSpec)  # the default-variant camera
    limits: ControllerLimits = field(default_factory=ControllerLimits)


class FrankaTaskEnv(gym.Env):
    """One task of FLORA's simulated Franka benchmark (see the module docstring for the spaces)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task_cls: type[Task],
        variant: str = "default",
        image_size: int | tuple[int, int] = 224,
        config: SimConfig | None = None,
    ) -> None:
        self.config = config or SimConfig()
        self.task_cls = task_cls
        height, width = (image_size, image_size) if isinstance(image_size, int) else image_size
        if min(height, width) < 8:
            raise ValueError(f"image_size {image_size!r} is too small (at least 8 pixels a side)")
        self.image_size = (int(height), int(width))
        rotation = self.config.rotation
        if rotation is None:
            rotation = task_cls.needs_rotation
        if task_cls.needs_rotation and not rotation:
            raise ValueError(f"task {task_cls.name!r} needs the rotation action (rotation=True)")
        self.rotation = rotation
        self.n_substeps = round(1.0 / (self.config.control_hz * self.config.physics_timestep))
        if self.n_substeps < 1:
            raise ValueError("control_hz is faster than the physics timestep")
        self.max_episode_steps = self.config.max_episode_steps or task_cls.max_episode_steps
        self.render_mode = "rgb_array" if self.config.render_rgb else None
        self._renderer: RgbdRenderer | None = None
        # Per variant: the task, its compiled model, the controller and the renderer (an OpenGL
        # context each: switching back to a variant costs nothing).
        self._cache: dict[str, tuple[Task, mujoco.MjModel, CartesianController, RgbdRenderer | None]] = {}
        self._load(get_variant(variant))

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(7 if rotation else 4,), dtype=np.float32)
        spaces: dict[str, gym.Space] = {
            "ee_pos": gym.spaces.Box(-2.0, 2.0, shape=(3,), dtype=np.float32),
            "ee_quat": gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32),
            "gripper_width": gym.spaces.Box(-0.005, 2 * MAX_FINGER + 0.005, shape=(1,), dtype=np.float32),
            "joint_pos": gym.spaces.Box(-math.pi * 1.25, math.pi * 1.25, shape=(7,), dtype=np.float32),
        }
        if self.config.render_rgb:
            spaces["rgb"] = gym.spaces.Box(0, 255, shape=(*self.image_size, 3), dtype=np.uint8)
        if self.config.render_depth:
            spaces["depth"] = gym.spaces.Box(
                0.0, np.float32(self._renderer.far), shape=self.image_size, dtype=np.float32
            )
        self.observation_space = gym.spaces.Dict(spaces)
        self._steps = 0
        self._max_stage = 0
        self._last_obs: dict[str, np.ndarray] | None = None
        self._gripper_cmd = -1.0

    # --- model per variant --------------------------------------------------------------------
    def _load(self, variant: Variant) -> None:
        """Make ``variant`` current, compiling its model the first time (scale and camera change it)."""
        if variant.name not in self._cache:
            task = self.task_cls(variant)
            camera = self.config.camera.rotated(variant.camera_azimuth_offset_deg)
            xml = scene_xml(
                task.name,
                task.scene_parts(),
                camera,
                self.image_size[::-1],
                self.config.physics_timestep,
            )
            model = mujoco.MjModel.from_xml_string(xml)
            controller = CartesianController(model, limits=self.config.limits)
            controller.solve_home(np.array(task.home_tcp), downward_rotation(task.home_yaw), _HOME_SEED)
            task.bind(model)
            renderer = None
            if self.config.render_rgb or self.config.render_depth:
                renderer = RgbdRenderer(
                    model,
                    CAMERA_NAME,
                    self.image_size[1],
                    self.image_size[0],
                    rgb=self.config.render_rgb,
                    depth=self.config.render_depth,
                )
            self._cache[variant.name] = (task, model, controller, renderer)
        self.variant = variant
        self.task, self.model, self.controller, self._renderer = self._cache[variant.name]
        self.data = mujoco.MjData(self.model)
        self._camera_id = self.model.camera(CAMERA_NAME).id

    # --- gymnasium API --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """New episode; ``options={"variant": name}`` switches the variant (same spaces)."""
        super().reset(seed=seed)
        options = dict(options or {})
        name = options.pop("variant", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; known: ['variant']")
        if name is not None and name != self.variant.name:
            self._load(get_variant(name))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.controller.reset(d, gripper_open=True)
        self._gripper_cmd = -1.0
        self.task.initialize_episode(d, self.np_random)
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=_SETTLE_SUBSTEPS)
        self._steps = 0
        self._max_stage = 0
        obs = self._observe()
        return obs, self._info()

    def step(self, action):
        """Advance one control step; a malformed action raises ValueError and changes nothing."""
        a = self.validate_action(action)
        lim = self.config.limits
        a = np.clip(a, -1.0, 1.0)
        delta_rot = a[3:6] * lim.max_rotation if self.rotation else None
        return self._advance(a[:3] * lim.max_translation, delta_rot, float(a[-1]))

    def hold(self):
        """Advance one control step with the arm holding its target and the gripper its command."""
        return self._advance(np.zeros(3), None, self._gripper_cmd)

    def render(self) -> np.ndarray | None:
        """The last colour image (``render_mode="rgb_array"``)."""
        if self._last_obs is None or "rgb" not in self._last_obs:
            return None
        return self._last_obs["rgb"]

    def close(self) -> None:
        for _, _, _, renderer in self._cache.values():
            if renderer is not None:
                renderer.close()

    # --- camera ----------------------------------------------------------------------------------
    def camera_intrinsics(self) -> Intrinsics:
        """Pinhole intrinsics of the images in the observation."""
        fovy = float(self.model.cam_fovy[self._camera_id])
        return Intrinsics.from_fovy(fovy, self.image_size[1], self.image_size[0])

    def camera_pose(self) -> np.ndarray:
        """4x4 world pose of the camera, OpenCV axes (x right, y down, z forward)."""
        return camera_pose(self.model, self.data, self._camera_id)

    # --- input checking --------------------------------------------------------------------------
    def validate_action(self, action) -> np.ndarray:
        """The action as a float array, or ValueError naming what is wrong with it."""
        dim = self.action_space.shape[0]
        layout = "[dx, dy, dz, drx, dry, drz, gripper]" if self.rotation else "[dx, dy, dz, gripper]"
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be {dim} numbers {layout}; got {action!r} ({exc})") from None
        if a.ndim != 1 or a.shape[0] != dim:
            raise ValueError(f"action must have shape ({dim},) {layout}; got shape {a.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"action has non-finite entries at indices {bad.tolist()}: {a.tolist()}")
        return a

    # --- internals -------------------------------------------------------------------------------
    def _advance(self, delta_pos: np.ndarray, delta_rot: np.ndarray | None, gripper: float):
        self._gripper_cmd = gripper
        finger = 0.5 * (1.0 - gripper) * MAX_FINGER
        m, d = self.model, self.data
        self.controller.move(d, delta_pos, delta_rot, finger)
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        self.task.after_control_step(d)
        self._steps += 1
        obs = self._observe()
        info = self._info()
        success = info["success"]
        terminated = bool(success and self.config.terminate_on_success)
        truncated = self._steps >= self.max_episode_steps
        return obs, float(success), terminated, truncated, info

    def _observe(self) -> dict[str, np.ndarray]:
        d = self.data
        pos, rot = self.controller.tcp_pose(d)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, rot.reshape(-1))
        obs = {
            "ee_pos": pos.astype(np.float32),
            "ee_quat": quat.astype(np.float32),
            "gripper_width": np.array([self.controller.gripper_width(d)], dtype=np.float32),
            "joint_pos": d.qpos[self.controller.qpos_idx].astype(np.float32),
        }
        if self._renderer is not None:
            rgb, depth = self._renderer.render(d)
            if rgb is not None:
                obs["rgb"] = rgb
            if depth is not None:
                obs["depth"] = depth
        self._last_obs = obs
        return obs

    def _info(self) -> dict[str, Any]:
        d, task = self.data, self.task
        stage_now = task.stage(d)
        self._max_stage = max(self._max_stage, stage_now)
        success = task.success(d)
        return {
            "success": bool(success),
            "task": task.name,
            "variant": self.variant.name,
            "step": self._steps,
            "ground_truth": {
                "keypoints": task.keypoints(d),
                "progress": float(np.clip(task.progress(d), 0.0, 1.0)),
                "stage": self._max_stage,
                "stage_now": stage_now,
                "stage_name": task.stage_names[self._max_stage],
                "layout": {k: v.copy() for k, v in task.layout.items()},
                # The commanded TCP target is the controller's, not the world's; oracles plan with it.
                "state": {
                    **task.privileged_state(d),
                    "tcp_target": self.controller.target_pos.copy(),
                    "gripper_command": self._gripper_cmd,
                },
            },
        }
