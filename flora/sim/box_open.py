"""``box_open``: grasp the handle of a box's hinged lid and rotate the lid open past a threshold.

The box is fixed to the table (as a clamped box is on the real bench); its lid turns about a
hinge along the box's back top edge, and a bar handle on posts near the lid's front edge is the
only good place to hold it. The bar is a cylinder parallel to the hinge, so a top-down grasp can
stay closed while the lid (and the bar with it) rotates inside the fingers.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from flora.sim.franka import TABLE_TOP, SceneParts
from flora.sim.task import Task, fmt, yaw_quat

# name -> (base rgb1, base rgb2, lid rgb1, lid rgb2, handle rgba)
_PALETTES = {
    "default": ("0.78 0.28 0.20", "0.62 0.20 0.14", "0.20 0.42 0.80", "0.14 0.30 0.62", "0.95 0.80 0.15 1"),
    "object1": ("0.25 0.62 0.30", "0.15 0.45 0.20", "0.92 0.88 0.74", "0.75 0.70 0.55", "0.15 0.15 0.18 1"),
    "object2": ("0.50 0.30 0.65", "0.36 0.20 0.50", "0.15 0.65 0.62", "0.10 0.48 0.45", "0.95 0.50 0.10 1"),
}


class BoxOpen(Task):
    """Open the lid of a box past ``open_angle`` by its handle."""

    name: ClassVar[str] = "box_open"
    stage_names: ClassVar[tuple[str, ...]] = ("reach_handle", "open_lid", "opened")
    max_episode_steps: ClassVar[int] = 100
    home_yaw: ClassVar[float] = 0.0  # fingers close along x: across the bar, which runs along y
    object_keypoints: ClassVar[dict[str, str]] = {
        "handle": "box_handle",
        "lid_front": "box_lid_front",
        "lid_center": "box_lid_center",
        "lid_back": "box_lid_back",
        "hinge": "box_hinge",
        "box_front": "box_front",
    }
    # (The handle bar is a few pixels wide: a pixel's depth may see the lid past it.)
    surface_keypoints: ClassVar[tuple[str, ...]] = ("lid_center", "lid_back")

    open_angle = 1.2  # radians (about 69 degrees): the success threshold
    training_ranges: ClassVar[dict[str, tuple[tuple[float, float], tuple[float, float]]]] = {
        "box": ((0.53, 0.0), (0.04, 0.08)),
    }
    max_yaw = 0.17  # training range of the box's yaw, +-radians

    def __init__(self, variant) -> None:
        super().__init__(variant)
        s = variant.object_scale
        self.hx, self.hy, self.hz = 0.075 * s, 0.10 * s, 0.045 * s  # base half sizes
        self.lid_t = 0.012 * s
        self.lid_hx = self.hx + 0.004 * s
        self.bar_x = -2.0 * self.lid_hx + 0.028 * s  # bar axis, in the lid (hinge) frame
        self.bar_z = self.lid_t + 0.045 * s
        self.bar_r = 0.0075 * s
        self.bar_half = 0.05 * s

    def scene_parts(self) -> SceneParts:
        s = self.variant.object_scale
        b1, b2, l1, l2, handle_rgba = _PALETTES[self.variant.palette]
        hx, hy, hz, t, lhx = self.hx, self.hy, self.hz, self.lid_t, self.lid_hx
        post_y = self.bar_half - 0.006 * s
        post_h = (self.bar_z - t) / 2.0
        assets = f"""
            <texture name="tex_box" type="2d" builtin="checker" rgb1="{b1}" rgb2="{b2}" width="128" height="128"
                     mark="random" random="0.06" markrgb="1 1 1"/>
            <material name="mat_box" texture="tex_box" texrepeat="3 3" texuniform="true" reflectance="0"/>
            <texture name="tex_lid" type="2d" builtin="gradient" rgb1="{l1}" rgb2="{l2}" width="128" height="128"
                     mark="random" random="0.05" markrgb="0.95 0.95 0.95"/>
            <material name="mat_lid" texture="tex_lid" texrepeat="2 2" texuniform="true" reflectance="0"/>
            """
        worldbody = f"""
            <body name="box" pos="0.5 0 {TABLE_TOP}">
              <geom name="box_base" type="box" size="{fmt((hx, hy, hz))}" pos="0 0 {hz:.6g}" material="mat_box"/>
              <site name="box_front" pos="{-hx:.6g} 0 {hz:.6g}" size="0.005" rgba="0 0 0 0" group="4"/>
              <site name="box_hinge" pos="{hx:.6g} 0 {2 * hz:.6g}" size="0.005" rgba="0 0 0 0" group="4"/>
              <body name="box_lid" pos="{hx:.6g} 0 {2 * hz + 0.0005:.6g}">
                <!-- Hinge friction holds the lid where it is let go of from about 60 degrees up. -->
                <joint name="lid_hinge" type="hinge" axis="0 1 0" range="0 1.95" damping="0.3"
                       frictionloss="0.1" armature="0.002"/>
                <geom name="box_lid" type="box" size="{fmt((lhx, hy + 0.004 * s, t / 2))}"
                      pos="{-lhx:.6g} 0 {t / 2:.6g}" material="mat_lid" mass="0.2"/>
                <geom name="box_post_l" type="box" size="{fmt((0.005 * s, 0.005 * s, post_h))}"
                      pos="{self.bar_x:.6g} {post_y:.6g} {t + post_h:.6g}" rgba="{handle_rgba}" mass="0.01"/>
                <geom name="box_post_r" type="box" size="{fmt((0.005 * s, 0.005 * s, post_h))}"
                      pos="{self.bar_x:.6g} {-post_y:.6g} {t + post_h:.6g}" rgba="{handle_rgba}" mass="0.01"/>
                <geom name="box_bar" type="capsule" size="{self.bar_r:.6g}"
                      fromto="{fmt((self.bar_x, -self.bar_half, self.bar_z, self.bar_x, self.bar_half, self.bar_z))}"
                      rgba="{handle_rgba}" mass="0.02" friction="1.2 0.01 0.0001"/>
                <site name="box_handle" pos="{self.bar_x:.6g} 0 {self.bar_z + self.bar_r:.6g}" size="0.005"
                      rgba="0 0 0 0" group="4"/>
                <site name="box_lid_front" pos="{-2 * lhx + 0.005:.6g} 0 {t:.6g}" size="0.005" rgba="0 0 0 0"
                      group="4"/>
                <site name="box_lid_center" pos="{-lhx + 0.02 * s:.6g} 0 {t:.6g}" size="0.005" rgba="0 0 0 0"
                      group="4"/>
                <site name="box_lid_back" pos="{-0.03 * s:.6g} {0.04 * s:.6g} {t:.6g}" size="0.005" rgba="0 0 0 0"
                      group="4"/>
              </body>
            </body>
            """
        return SceneParts(assets=assets, worldbody=worldbody)

    def bind(self, model: mujoco.MjModel) -> None:
        super().bind(model)
        self._box = model.body("box").id
        self._lid = model.body("box_lid").id
        self._hinge_qpos = model.jnt_qposadr[model.joint("lid_hinge").id]
        self._bar_geom = model.geom("box_bar").id

    def initialize_episode(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        xy = self.sample_layout(rng)["box"]
        yaw = rng.uniform(-self.max_yaw, self.max_yaw)
        self.model.body_pos[self._box] = (xy[0], xy[1], TABLE_TOP)
        self.model.body_quat[self._box] = yaw_quat(yaw)
        data.qpos[self._hinge_qpos] = 0.0

    # --- ground truth -------------------------------------------------------------------------
    def lid_angle(self, data: mujoco.MjData) -> float:
        return float(data.qpos[self._hinge_qpos])

    def handle_grasped(self, data: mujoco.MjData) -> bool:
        return self.grasped(data, {self._lid})

    def success(self, data: mujoco.MjData) -> bool:
        return self.lid_angle(data) >= self.open_angle

    def progress(self, data: mujoco.MjData) -> float:
        # 30% for getting the hand onto the handle, 70% for the lid angle; 1 exactly at success.
        if self.success(data):
            return 1.0
        opened = float(np.clip(self.lid_angle(data) / self.open_angle, 0.0, 1.0))
        if opened > 0.05 or self.handle_grasped(data):
            reach = 1.0
        else:
            dist = np.linalg.norm(self.site(data, "tcp") - self.site(data, "handle"))
            reach = 1.0 - float(np.clip(dist / 0.3, 0.0, 1.0))
        return min(0.3 * reach + 0.7 * opened, 0.999)

    def stage(self, data: mujoco.MjData) -> int:
        if self.success(data):
            return 2
        if self.handle_grasped(data) or self.lid_angle(data) > 0.1:
            return 1
        return 0

    def privileged_state(self, data: mujoco.MjData) -> dict[str, np.ndarray | float | bool]:
        lid_rot = data.xmat[self._lid].reshape(3, 3)
        return {
            "lid_angle": self.lid_angle(data),
            "open_angle": self.open_angle,
            "hinge_pos": data.xpos[self._lid].copy(),
            "hinge_axis": lid_rot[:, 1].copy(),
            # Grasp point: the bar's axis (the handle keypoint is on the bar's top surface).
            "bar_center": data.geom_xpos[self._bar_geom].copy(),
            "bar_radius": self.bar_r,
            "handle_grasped": self.handle_grasped(data),
            "lid_top_z": float(data.xpos[self._lid][2] + self.lid_t),
        }
