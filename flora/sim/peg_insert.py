"""``peg_insert``: pick up a peg standing on the table and insert it into a tight hole.

The peg is a cylinder; the hole is square, 4 mm wider than the peg's diameter (2 mm a side), cut
into a block fixed to the table. A round peg in a square hole needs no yaw alignment, so the task
is solvable with translation actions alone, while the clearance still demands millimetre
precision and the peg still jams against the rim when it arrives off-centre.
"""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from flora.sim.franka import TABLE_TOP, SceneParts
from flora.sim.task import Task, fmt, yaw_quat

# name -> (peg rgb1, peg rgb2, fixture rgb1, fixture rgb2)
_PALETTES = {
    "default": ("0.90 0.45 0.10", "0.70 0.25 0.05", "0.35 0.45 0.60", "0.25 0.33 0.46"),
    "object1": ("0.20 0.70 0.30", "0.10 0.50 0.20", "0.85 0.75 0.45", "0.68 0.58 0.32"),
    "object2": ("0.60 0.25 0.75", "0.42 0.15 0.55", "0.15 0.40 0.40", "0.08 0.28 0.30"),
}


class PegInsert(Task):
    """Insert the peg at least ``insert_depth`` into the hole."""

    name: ClassVar[str] = "peg_insert"
    stage_names: ClassVar[tuple[str, ...]] = ("reach_peg", "carry_peg", "insert", "inserted")
    max_episode_steps: ClassVar[int] = 150
    home_yaw: ClassVar[float] = 0.0
    object_keypoints: ClassVar[dict[str, str]] = {
        "peg_top": "peg_top",
        "peg_bottom": "peg_bottom",
        "hole": "peg_hole",
        "hole_bottom": "peg_hole_bottom",
        "fixture_top_a": "peg_fixture_top_a",
        "fixture_top_b": "peg_fixture_top_b",
    }
    surface_keypoints: ClassVar[tuple[str, ...]] = ("peg_top", "fixture_top_a", "fixture_top_b")

    clearance = 0.004  # hole side minus peg diameter, metres (not scaled: the tolerance is the task)
    training_ranges: ClassVar[dict[str, tuple[tuple[float, float], tuple[float, float]]]] = {
        "peg": ((0.46, -0.12), (0.04, 0.05)),
        "fixture": ((0.54, 0.12), (0.04, 0.05)),
    }
    max_fixture_yaw = 0.5  # training range of the fixture's yaw, +-radians

    def __init__(self, variant) -> None:
        super().__init__(variant)
        s = variant.object_scale
        self.peg_r = 0.012 * s
        self.peg_half = 0.05 * s
        self.hole_half = self.peg_r + self.clearance / 2  # half side of the square hole
        self.block_half = 0.05 * s
        self.block_h = 0.05 * s
        self.floor_t = 0.008 * s
        self.insert_depth = 0.03 * s  # success: peg bottom this far below the rim

    def scene_parts(self) -> SceneParts:
        p1, p2, f1, f2 = _PALETTES[self.variant.palette]
        r, hp, a, w, h, tb = self.peg_r, self.peg_half, self.hole_half, self.block_half, self.block_h, self.floor_t
        side = (w - a) / 2  # half thickness of the walls around the hole
        wall_c = a + side
        assets = f"""
            <texture name="tex_peg" type="2d" builtin="checker" rgb1="{p1}" rgb2="{p2}" width="64" height="64"
                     mark="random" random="0.08" markrgb="1 1 1"/>
            <material name="mat_peg" texture="tex_peg" texrepeat="2 2" reflectance="0"/>
            <texture name="tex_fixture" type="2d" builtin="checker" rgb1="{f1}" rgb2="{f2}" width="128"
                     height="128" mark="random" random="0.06" markrgb="0.95 0.95 0.95"/>
            <material name="mat_fixture" texture="tex_fixture" texrepeat="30 30" texuniform="true"
                      reflectance="0"/>
            """
        walls = [
            ("px", (wall_c, 0.0), (side, w)),
            ("nx", (-wall_c, 0.0), (side, w)),
            ("py", (0.0, wall_c), (a, side)),
            ("ny", (0.0, -wall_c), (a, side)),
        ]
        wall_xml = "".join(
            f'<geom name="peg_wall_{n}" type="box" size="{fmt((*hs, h / 2))}" pos="{fmt((*c, h / 2))}" '
            f'material="mat_fixture"/>'
            for n, c, hs in walls
        )
        worldbody = f"""
            <body name="peg_fixture" pos="0.55 0.1 {TABLE_TOP}">
              {wall_xml}
              <geom name="peg_hole_floor" type="box" size="{fmt((a, a, tb / 2))}" pos="0 0 {tb / 2:.6g}"
                    material="mat_fixture"/>
              <site name="peg_hole" pos="0 0 {h:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
              <site name="peg_hole_bottom" pos="0 0 {tb:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
              <site name="peg_fixture_top_a" pos="{wall_c:.6g} 0 {h:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
              <site name="peg_fixture_top_b" pos="{-wall_c:.6g} 0 {h:.6g}" size="0.004" rgba="0 0 0 0"
                    group="4"/>
            </body>
            <body name="peg" pos="0.45 -0.1 {TABLE_TOP + hp:.6g}">
              <freejoint name="peg_free"/>
              <geom name="peg" type="cylinder" size="{r:.6g} {hp:.6g}" material="mat_peg" mass="0.05"
                    friction="1.0 0.01 0.0001" condim="4"/>
              <site name="peg_top" pos="0 0 {hp:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
              <site name="peg_bottom" pos="0 0 {-hp:.6g}" size="0.004" rgba="0 0 0 0" group="4"/>
            </body>
            """
        return SceneParts(assets=assets, worldbody=worldbody)

    def bind(self, model: mujoco.MjModel) -> None:
        super().bind(model)
        self._peg = model.body("peg").id
        self._fixture = model.body("peg_fixture").id
        self._peg_qpos = model.jnt_qposadr[model.joint("peg_free").id]
        self._start_dist = 1.0

    def initialize_episode(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        layout = self.sample_layout(rng)
        peg_xy, fixture_xy = layout["peg"], layout["fixture"]
        yaw = rng.uniform(-self.max_fixture_yaw, self.max_fixture_yaw)
        self.model.body_pos[self._fixture] = (fixture_xy[0], fixture_xy[1], TABLE_TOP)
        self.model.body_quat[self._fixture] = yaw_quat(yaw)
        q = self._peg_qpos
        data.qpos[q : q + 3] = (peg_xy[0], peg_xy[1], TABLE_TOP + self.peg_half)
        data.qpos[q + 3 : q + 7] = yaw_quat(rng.uniform(-np.pi, np.pi))
        self._start_dist = max(float(np.linalg.norm(fixture_xy - peg_xy)), 1e-3)

    # --- ground truth -------------------------------------------------------------------------
    def _geometry(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(peg bottom xyz, hole rim centre xyz, xy offset peg-hole, depth of the peg below the rim)."""
        bottom = self.site(data, "peg_bottom")
        hole = self.site(data, "hole")
        offset = float(np.linalg.norm(bottom[:2] - hole[:2]))
        return bottom, hole, offset, float(hole[2] - bottom[2])

    def peg_grasped(self, data: mujoco.MjData) -> bool:
        return self.grasped(data, {self._peg})

    def success(self, data: mujoco.MjData) -> bool:
        _, _, offset, depth = self._geometry(data)
        return offset < self.hole_half and depth >= self.insert_depth

    def progress(self, data: mujoco.MjData) -> float:
        # 15% reach, 15% lift, 35% carry over the hole, 35% insertion; 1 exactly at success.
        if self.success(data):
            return 1.0
        bottom, _, offset, depth = self._geometry(data)
        grasped = self.peg_grasped(data)
        lifted = bottom[2] > TABLE_TOP + 0.01
        if grasped or lifted:
            reach = 1.0
        else:
            grasp_point = self.site(data, "peg_top") - [0.0, 0.0, 0.02]
            reach = 1.0 - float(np.clip(np.linalg.norm(self.site(data, "tcp") - grasp_point) / 0.3, 0.0, 1.0))
        carry = 1.0 - float(np.clip(offset / self._start_dist, 0.0, 1.0))
        inserted = 0.0
        if offset < self.hole_half + 0.003:
            inserted = float(np.clip((depth + 0.03) / (self.insert_depth + 0.03), 0.0, 1.0))
        lift = 1.0 if (lifted or inserted > 0) else 0.0
        return min(0.15 * reach + 0.15 * lift + 0.35 * carry + 0.35 * inserted, 0.999)

    def stage(self, data: mujoco.MjData) -> int:
        if self.success(data):
            return 3
        bottom, _, offset, depth = self._geometry(data)
        if offset < 0.01 and depth > -0.03 and (self.peg_grasped(data) or depth > 0):
            return 2
        if self.peg_grasped(data) or bottom[2] > TABLE_TOP + 0.01:
            return 1
        return 0

    def privileged_state(self, data: mujoco.MjData) -> dict[str, np.ndarray | float | bool]:
        bottom, hole, offset, depth = self._geometry(data)
        return {
            "peg_top": self.site(data, "peg_top").copy(),
            "peg_bottom": bottom.copy(),
            "peg_pos": data.xpos[self._peg].copy(),
            "peg_axis": data.xmat[self._peg].reshape(3, 3)[:, 2].copy(),
            "hole": hole.copy(),
            "hole_offset": offset,
            "insert_depth_now": depth,
            "insert_depth_goal": self.insert_depth,
            "hole_half_side": self.hole_half,
            "peg_radius": self.peg_r,
            "peg_grasped": self.peg_grasped(data),
        }
