"""``bulb_unscrew``: turn a bulb out of its socket (more than one full turn), then set it on the table.

The thread is modelled with joints, not contact: the bulb hangs off the socket on six scalar
joints (x, y, z slides; yaw, roll, pitch hinges). While it is screwed in, equality constraints
hold x, y, roll and pitch at zero and couple the rise to the turn, ``z = pitch * yaw / 2 pi``
(a right-hand thread: counter-clockwise seen from above unscrews). Once the bulb has turned
``free_turns`` it is out of the thread: the env switches those constraints off and the six joints
make it a free body that can be lifted, carried and put down. Screwing it back in is not modelled.
"""

from __future__ import annotations

import math
from typing import ClassVar

import mujoco
import numpy as np

from flora.sim.franka import TABLE_TOP, SceneParts
from flora.sim.task import Task, fmt

# name -> (glass rgb1, glass rgb2, base rgb1, base rgb2, socket rgba)
_PALETTES = {
    "default": ("0.98 0.92 0.55", "0.90 0.78 0.30", "0.70 0.72 0.75", "0.45 0.47 0.50", "0.20 0.22 0.28 1"),
    "object1": ("0.60 0.85 0.98", "0.35 0.65 0.90", "0.85 0.65 0.30", "0.65 0.45 0.15", "0.55 0.15 0.15 1"),
    "object2": ("0.98 0.70 0.80", "0.85 0.45 0.60", "0.40 0.40 0.40", "0.20 0.20 0.20", "0.15 0.45 0.25 1"),
}

_JOINTS = ("bulb_x", "bulb_y", "bulb_z", "bulb_yaw", "bulb_roll", "bulb_pitch")
_LOCKS = ("bulb_lock_x", "bulb_lock_y", "bulb_lock_roll", "bulb_lock_pitch", "bulb_thread")


class BulbUnscrew(Task):
    """Unscrew the bulb (``free_turns`` counter-clockwise turns) and leave it upright on the table,
    clear of the socket and let go of."""

    name: ClassVar[str] = "bulb_unscrew"
    stage_names: ClassVar[tuple[str, ...]] = ("reach_bulb", "unscrew", "carry_bulb", "placed")
    max_episode_steps: ClassVar[int] = 300
    # Fingers across the bulb with the wrist (joint 7) near +1 rad: the counter-clockwise turns
    # that unscrew drive joint 7 negative, and this leaves ~2.2 rad of travel per grasp.
    home_yaw: ClassVar[float] = -2.5
    home_tcp: ClassVar[tuple[float, float, float]] = (0.42, 0.0, 0.32)
    needs_rotation: ClassVar[bool] = True
    object_keypoints: ClassVar[dict[str, str]] = {
        "bulb_top": "bulb_top",
        "bulb_center": "bulb_center",
        "bulb_base": "bulb_base",
        "socket": "bulb_socket_top",
        "socket_rim": "bulb_socket_rim",
    }
    surface_keypoints: ClassVar[tuple[str, ...]] = ("bulb_top", "socket_rim")

    thread_pitch = 0.006  # metres of rise per turn
    free_turns = 1.25  # turns until the bulb leaves the thread
    training_ranges: ClassVar[dict[str, tuple[tuple[float, float], tuple[float, float]]]] = {
        "socket": ((0.50, 0.02), (0.04, 0.07)),
    }

    def __init__(self, variant) -> None:
        super().__init__(variant)
        s = variant.object_scale
        self.socket_r, self.socket_h = 0.04 * s, 0.04 * s
        self.base_r, self.base_half = 0.013 * s, 0.012 * s
        self.neck_r, self.neck_half = 0.017 * s, 0.006 * s
        self.glass_r = 0.028 * s
        self.glass_z = 2 * self.base_half + 2 * self.neck_half + self.glass_r * 0.8
        self.free_angle = self.free_turns * 2.0 * math.pi

    def scene_parts(self) -> SceneParts:
        g1, g2, b1, b2, socket_rgba = _PALETTES[self.variant.palette]
        k = self.thread_pitch / (2.0 * math.pi)
        sh, top = self.socket_h, self.glass_z + self.glass_r
        assets = f"""
            <texture name="tex_glass" type="2d" builtin="checker" rgb1="{g1}" rgb2="{g2}" width="64" height="64"
                     mark="random" random="0.05" markrgb="1 1 1"/>
            <material name="mat_glass" texture="tex_glass" texrepeat="3 3" reflectance="0" specular="0.4"/>
            <texture name="tex_screw" type="2d" builtin="checker" rgb1="{b1}" rgb2="{b2}" width="64" height="64"/>
            <material name="mat_screw" texture="tex_screw" texrepeat="4 2" reflectance="0"/>
            <texture name="tex_socket" type="2d" builtin="gradient" rgb1="{socket_rgba[:-2]}" rgb2="0.05 0.05 0.05"
                     width="64" height="64" mark="random" random="0.05" markrgb="0.8 0.8 0.8"/>
            <material name="mat_socket" texture="tex_socket" reflectance="0"/>
            """
        # A little friction on the turn keeps the bulb where the hand left it between regrasps.
        friction = {"bulb_yaw": ' frictionloss="0.03"'}
        joints = "".join(
            f'<joint name="{n}" type="{t}" axis="{a}" armature="0.0002" damping="0.002"{friction.get(n, "")}/>'
            for n, t, a in zip(
                _JOINTS,
                ("slide",) * 3 + ("hinge",) * 3,
                ("1 0 0", "0 1 0", "0 0 1", "0 0 1", "1 0 0", "0 1 0"),
                strict=True,
            )
        )
        worldbody = f"""
            <body name="bulb_socket" pos="0.5 0 {TABLE_TOP}">
              <geom name="bulb_socket" type="cylinder" size="{self.socket_r:.6g} {sh / 2:.6g}" pos="0 0 {sh / 2:.6g}"
                    material="mat_socket"/>
              <geom name="bulb_collar" type="cylinder" size="{self.base_r + 0.006:.6g} {0.006:.6g}"
                    pos="0 0 {sh + 0.006:.6g}" rgba="{socket_rgba}" contype="0" conaffinity="0"/>
              <site name="bulb_socket_top" pos="0 0 {sh:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
              <site name="bulb_socket_rim" pos="{self.socket_r - 0.006:.6g} 0 {sh:.6g}" size="0.004" rgba="0 0 0 0"
                    group="4"/>
              <body name="bulb" pos="0 0 {sh:.6g}">
                {joints}
                <geom name="bulb_screw" type="cylinder" size="{self.base_r:.6g} {self.base_half:.6g}"
                      pos="0 0 {self.base_half:.6g}" material="mat_screw" mass="0.02"/>
                <geom name="bulb_neck" type="cylinder" size="{self.neck_r:.6g} {self.neck_half:.6g}"
                      pos="0 0 {2 * self.base_half + self.neck_half:.6g}" material="mat_screw" mass="0.005"/>
                <geom name="bulb_glass" type="sphere" size="{self.glass_r:.6g}" pos="0 0 {self.glass_z:.6g}"
                      material="mat_glass" mass="0.025" friction="1.2 0.02 0.0001" condim="4"/>
                <site name="bulb_top" pos="0 0 {top:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
                <site name="bulb_center" pos="0 0 {self.glass_z:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
                <site name="bulb_base" pos="0 0 0" size="0.004" rgba="0 0 0 0" group="4"/>
              </body>
            </body>
            """
        # The thread is written yaw = z / k, not z = k * yaw: MuJoCo sizes a constraint's
        # softness from its joints' inverse inertias, ignoring the coefficient, and the light
        # bulb's yaw inverse inertia (~5000) made z = k * yaw so soft that it barely acted.
        # Timeconst 5 ms keeps the bulb on its axis against the squeeze of the gripper.
        eq = 'solref="0.005 1"'
        equality = f"""
            <joint name="bulb_lock_x" joint1="bulb_x" {eq}/>
            <joint name="bulb_lock_y" joint1="bulb_y" {eq}/>
            <joint name="bulb_lock_roll" joint1="bulb_roll" {eq}/>
            <joint name="bulb_lock_pitch" joint1="bulb_pitch" {eq}/>
            <joint name="bulb_thread" joint1="bulb_yaw" joint2="bulb_z" polycoef="{fmt((0, 1.0 / k, 0, 0, 0))}"
                   {eq}/>
            """
        return SceneParts(assets=assets, worldbody=worldbody, equality=equality)

    def bind(self, model: mujoco.MjModel) -> None:
        super().bind(model)
        self._socket = model.body("bulb_socket").id
        self._bulb = model.body("bulb").id
        self._table_geom = model.geom("table").id
        self._bulb_geoms = {model.geom(n).id for n in ("bulb_screw", "bulb_neck", "bulb_glass")}
        self._q = {n: model.jnt_qposadr[model.joint(n).id] for n in _JOINTS}
        self._dof = np.array([model.jnt_dofadr[model.joint(n).id] for n in _JOINTS])
        self._locks = np.array([model.equality(n).id for n in _LOCKS])

    def initialize_episode(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        xy = self.sample_layout(rng)["socket"]
        self.model.body_pos[self._socket] = (xy[0], xy[1], TABLE_TOP)
        # Start screwed fully in; equality activity is reset to the model's (active) by mj_resetData.
        for n in _JOINTS:
            data.qpos[self._q[n]] = 0.0

    def after_control_step(self, data: mujoco.MjData) -> None:
        # Out of the thread: drop the constraints; the bulb is a free body from here on.
        if data.eq_active[self._locks[0]] and self.turned(data) >= self.free_angle:
            data.eq_active[self._locks] = 0

    # --- ground truth -------------------------------------------------------------------------
    def turned(self, data: mujoco.MjData) -> float:
        """Radians turned counter-clockwise since the start (the thread's coordinate)."""
        return float(data.qpos[self._q["bulb_yaw"]])

    def is_free(self, data: mujoco.MjData) -> bool:
        return not bool(data.eq_active[self._locks[0]])

    def bulb_grasped(self, data: mujoco.MjData) -> bool:
        return self.grasped(data, {self._bulb})

    def _touches_table(self, data: mujoco.MjData) -> bool:
        n = data.ncon
        table, bulb = self._table_geom, self._bulb_geoms
        return any(
            (g1 == table and g2 in bulb) or (g2 == table and g1 in bulb)
            for g1, g2 in zip(data.contact.geom1[:n].tolist(), data.contact.geom2[:n].tolist(), strict=True)
        )

    def _away_from_socket(self, data: mujoco.MjData) -> float:
        return float(np.linalg.norm(self.site(data, "bulb_center")[:2] - data.xpos[self._socket][:2]))

    def success(self, data: mujoco.MjData) -> bool:
        if not self.is_free(data):
            return False
        left, right = self.fingers_touch(data, {self._bulb})
        still = float(np.linalg.norm(data.qvel[self._dof[:3]])) < 0.05
        # Placed, not dropped: standing within 30 degrees of upright.
        upright = float(data.xmat[self._bulb][8]) > np.cos(np.radians(30.0))
        return (
            self._touches_table(data)
            and not (left or right)
            and still
            and upright
            and self._away_from_socket(data) > self.socket_r + self.glass_r
        )

    def progress(self, data: mujoco.MjData) -> float:
        # 10% reach, 60% unscrewing, 20% carrying clear of the socket, 10% letting go on the table.
        if self.success(data):
            return 1.0
        turned = float(np.clip(self.turned(data) / self.free_angle, 0.0, 1.0))
        if turned > 0.02 or self.bulb_grasped(data):
            reach = 1.0
        else:
            dist = np.linalg.norm(self.site(data, "tcp") - self.site(data, "bulb_center"))
            reach = 1.0 - float(np.clip(dist / 0.3, 0.0, 1.0))
        carry = 0.0
        if self.is_free(data):
            carry = float(np.clip(self._away_from_socket(data) / (self.socket_r + self.glass_r), 0.0, 1.0))
        placed = 0.5 if (carry >= 1.0 and self._touches_table(data)) else 0.0
        return min(0.1 * reach + 0.6 * turned + 0.2 * carry + 0.1 * placed, 0.999)

    def stage(self, data: mujoco.MjData) -> int:
        if self.success(data):
            return 3
        if self.is_free(data):
            return 2
        if self.bulb_grasped(data) or self.turned(data) > 0.1:
            return 1
        return 0

    def privileged_state(self, data: mujoco.MjData) -> dict[str, np.ndarray | float | bool]:
        return {
            "bulb_center": self.site(data, "bulb_center").copy(),
            "bulb_base": self.site(data, "bulb_base").copy(),
            "bulb_radius": self.glass_r,
            "socket_top": self.site(data, "socket").copy(),
            "socket_radius": self.socket_r,
            "turned": self.turned(data),
            "free_angle": self.free_angle,
            "thread_pitch": self.thread_pitch,
            "free": self.is_free(data),
            "bulb_grasped": self.bulb_grasped(data),
            "bulb_on_table": self._touches_table(data),
        }
