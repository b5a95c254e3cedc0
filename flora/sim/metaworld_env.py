"""Meta-World v3 tasks as RGB-D episodes for the reward-quality benchmark (paper VI-A, Table I).

Meta-World's own environments, scripted policies and dense rewards — code no one here wrote — are
the ground truth; this module only looks at them through a camera and moves things around for the
OOD variants. Facts it relies on (NOTES.md): ``mujoco.Renderer`` on ``env.model``/``env.data``
renders fast RGB and metric depth (shadows off); ``site_rgba[:, 3] = 0`` hides the goal marker;
positions come from ``_last_rand_vec`` with ``_freeze_rand_vec = True`` before ``reset()``.

The camera is a fixed free camera (``mjvCamera``) looking at the workspace from the robot's right,
so the fronts the objects turn to the robot (drawer fronts, handles, the door) are in view;
``viewpoint`` rotates it 30° about the vertical axis through the point it looks at.
Intrinsics follow from MuJoCo's vertical field of view (``model.vis.global_.fovy``).

RoIs come from the scene, with no per-task code (:func:`scene_rois`):

* ``gripper``: the Sawyer's ``hand`` body and every body under it (claws, pads);
* the task's bodies are the top-level bodies Meta-World declares after the robot's ``mocap`` body,
  with their subtrees; of those, ``object`` = the bodies that can move (a joint on the body or on an
  ancestor inside the task's subtree), ``target`` = the static ones;
* only visible geoms count (render groups 0–2, alpha > 0).

A task spec may name bodies instead (``scene: {object: [...], target: [...]}``) for a scene where
the rule picks wrongly; none of the shipped specs needs it.

Variants (:class:`MetaWorldVariant`): ``id`` (Meta-World's own start distribution), ``position``
(object and hand start shifted by the same vector in x; the benchmark picks the largest shift up to
the paper's 40 cm at which the scripted policy still succeeds), ``viewpoint`` (camera +30° azimuth)
and ``object`` (task objects recoloured and their visual geoms scaled; the collision geoms, and so
the mechanics and Meta-World's reward, are unchanged).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

__all__ = [
    "MetaWorldScene",
    "MetaWorldVariant",
    "SceneRois",
    "make_policy",
    "scene_rois",
    "variant",
]

ROI_NAMES = ("gripper", "object", "target")


@dataclass(frozen=True)
class CameraPose:
    """A free MuJoCo camera: the point it looks at and its distance, azimuth and elevation (degrees)."""

    lookat: tuple[float, float, float] = (-0.05, 0.65, 0.05)
    distance: float = 1.55
    azimuth: float = 145.0
    elevation: float = -40.0


@dataclass(frozen=True)
class MetaWorldVariant:
    """One distribution of episodes of a task (the paper's ID and three OOD shifts)."""

    name: str
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Metres added to the object's and the hand's start (every xyz block of Meta-World's rand vec)."""
    azimuth_offset: float = 0.0
    """Degrees the camera is turned about the vertical axis through its look-at point."""
    object_colour: tuple[float, float, float, float] | None = None
    target_colour: tuple[float, float, float, float] | None = None
    object_scale: float = 1.0
    """Scale of the task bodies' visual geoms (about their body origins)."""


VARIANTS: dict[str, MetaWorldVariant] = {
    "id": MetaWorldVariant("id"),
    "position": MetaWorldVariant("position", shift=(0.2, 0.0, 0.0)),
    "viewpoint": MetaWorldVariant("viewpoint", azimuth_offset=30.0),
    "object": MetaWorldVariant("object", object_colour=(0.15, 0.35, 0.95, 1.0), target_colour=(0.2, 0.75, 0.3, 1.0),
                               object_scale=1.25),
}


def variant(name: str, shift_x: float | None = None) -> MetaWorldVariant:
    """The variant ``name`` (id, position, viewpoint, object); ``shift_x`` sets the position shift."""
    if name not in VARIANTS:
        raise ValueError(f"unknown Meta-World variant {name!r}; known: {', '.join(VARIANTS)}")
    v = VARIANTS[name]
    if shift_x is not None:
        if name != "position":
            raise ValueError("shift_x applies to the position variant only")
        v = replace(v, shift=(float(shift_x), 0.0, 0.0))
    return v


@dataclass(frozen=True)
class SceneRois:
    """Body ids per RoI (gripper, object, target) and whether the object hangs on the target."""

    bodies: dict[str, tuple[int, ...]]
    object_on_target: bool
    names: dict[str, tuple[str, ...]] = field(default_factory=dict)


def _visible_geoms(model: mujoco.MjModel, bodies: Sequence[int]) -> list[int]:
    body_set = set(bodies)
    return [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in body_set
            and int(model.geom_group[g]) <= 2 and float(model.geom_rgba[g, 3]) > 0.0]


def _subtree(model: mujoco.MjModel, root: int) -> list[int]:
    out = [root]
    for b in range(root + 1, model.nbody):
        if int(model.body_parentid[b]) in out:
            out.append(b)
    return out


def scene_rois(model: mujoco.MjModel, overrides: Mapping[str, Sequence[str]] | None = None) -> SceneRois:
    """The gripper, object and target bodies of a Meta-World scene (module docstring)."""
    hand = model.body("hand").id
    gripper = _subtree(model, hand)
    mocap = model.body("mocap").id
    task_bodies: list[int] = []
    for b in range(mocap + 1, model.nbody):
        if int(model.body_parentid[b]) == 0:
            task_bodies += _subtree(model, b)
    moving, static = [], []
    for b in task_bodies:
        chain, k = [], b
        while k != 0:
            chain.append(k)
            k = int(model.body_parentid[k])
        (moving if any(int(model.body_jntnum[c]) > 0 for c in chain) else static).append(b)
    bodies = {"gripper": gripper, "object": moving, "target": static}
    for roi, names in (overrides or {}).items():
        if roi not in ROI_NAMES:
            raise ValueError(f"scene override for unknown RoI {roi!r}; RoIs are {', '.join(ROI_NAMES)}")
        try:
            ids = [model.body(str(n)).id for n in names]
        except KeyError as exc:
            raise ValueError(f"scene override {roi}: no body {exc} in this Meta-World scene") from None
        bodies[roi] = [i for root in ids for i in _subtree(model, root)]
    for roi, ids in bodies.items():
        if not _visible_geoms(model, ids):
            raise ValueError(f"RoI {roi!r}: no visible geom on bodies {[model.body(i).name for i in ids]}; "
                             "name its bodies in the spec's scene section")
    on_target = any(int(model.body_parentid[b]) in bodies["target"] for b in bodies["object"])
    return SceneRois({k: tuple(v) for k, v in bodies.items()}, on_target,
                     {k: tuple(model.body(i).name for i in v) for k, v in bodies.items()})


def env_class(task: str) -> type:
    """Meta-World's goal-observable v3 class for ``task`` (``lever-pull`` or ``lever-pull-v3``)."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE as envs

    key = (task if task.endswith("-v3") else f"{task}-v3") + "-goal-observable"
    if key not in envs:
        known = sorted(k.removesuffix("-v3-goal-observable") for k in envs)
        raise ValueError(f"unknown Meta-World v3 task {task!r}; known: {', '.join(known)}")
    return envs[key]


class MetaWorldScene:
    """One Meta-World v3 env of a variant, with an RGB-D camera and segmentation for RoIs.

    ``reset(seed)`` draws the start configuration from Meta-World's own reset space with a
    generator seeded by ``seed`` (then adds the variant's shift); ``step(action)`` returns
    (obs, dense reward, success).
    """

    def __init__(self, task: str, variant: MetaWorldVariant, image_size: int = 128,
                 camera: CameraPose | None = None, overrides: Mapping[str, Sequence[str]] | None = None) -> None:
        self.task = task.removesuffix("-v3")
        self.variant = variant
        self.image_size = int(image_size)
        self.env = env_class(task)(seed=0)
        self.model, self.data = self.env.model, self.env.data
        self.model.site_rgba[:, 3] = 0.0  # goal markers and other sites are not part of the scene
        self.model.vis.quality.offsamples = 0
        self.rois = scene_rois(self.model, overrides)
        self._base_hand = np.array(self.env.hand_init_pos, dtype=np.float64)
        self._apply_appearance()
        pose = camera or CameraPose()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.lookat[:] = pose.lookat
        self.camera.distance = pose.distance
        self.camera.azimuth = pose.azimuth + variant.azimuth_offset
        self.camera.elevation = pose.elevation
        self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        self._seg = mujoco.Renderer(self.model, self.image_size, self.image_size)
        self._seg.enable_segmentation_rendering()
        fy = 0.5 * self.image_size / math.tan(math.radians(float(self.model.vis.global_.fovy)) / 2)
        c = (self.image_size - 1) / 2.0
        self.intrinsics = {"fx": fy, "fy": fy, "cx": c, "cy": c, "width": self.image_size, "height": self.image_size}
        self.rand_vec = np.zeros(0)

    def _apply_appearance(self) -> None:
        v = self.variant
        m = self.model
        for roi, colour in (("object", v.object_colour), ("target", v.target_colour)):
            if colour is None:
                continue
            for g in _visible_geoms(m, self.rois.bodies[roi]):
                m.geom_matid[g] = -1
                m.geom_rgba[g] = colour
        if v.object_scale != 1.0:
            s = float(v.object_scale)
            task_geoms = _visible_geoms(m, self.rois.bodies["object"] + self.rois.bodies["target"])
            scaled_meshes: set[int] = set()
            for g in task_geoms:
                m.geom_pos[g] *= s
                if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH):
                    mesh = int(m.geom_dataid[g])
                    if mesh not in scaled_meshes:  # meshes are shared between geoms: scale each once
                        a, n = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
                        m.mesh_vert[a:a + n] *= s
                        scaled_meshes.add(mesh)
                else:
                    m.geom_size[g] *= s

    def reset(self, seed: int) -> np.ndarray:
        env = self.env
        space = env._random_reset_space
        rng = np.random.default_rng(int(seed))
        vec = rng.uniform(space.low, space.high, size=space.low.size)
        shift = np.asarray(self.variant.shift, dtype=np.float64)
        if np.any(shift):
            if vec.size % 3:
                raise ValueError(f"{self.task}: rand vec of size {vec.size} has no xyz blocks to shift")
            vec = (vec.reshape(-1, 3) + shift).reshape(-1)
        env.hand_init_pos = self._base_hand + shift
        env._last_rand_vec = vec
        env._freeze_rand_vec = True
        self.rand_vec = vec
        env.seed(int(seed))
        obs, _ = env.reset()
        return obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        obs, reward, _, _, info = self.env.step(np.asarray(action, dtype=np.float32))
        return obs, float(reward), bool(info["success"])

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) float32 depth in metres of the current state."""
        r = self._renderer
        r.update_scene(self.data, camera=self.camera)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=self.camera)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        return rgb, depth

    def roi_masks(self) -> dict[str, np.ndarray]:
        """(H, W) bool mask per RoI in the current state, from a segmentation render."""
        self._seg.update_scene(self.data, camera=self.camera)
        seg = self._seg.render()
        geom = seg[..., 0].astype(np.int64)
        geom[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        body = np.where(geom >= 0, self.model.geom_bodyid[np.clip(geom, 0, None)], -1)
        return {n: np.isin(body, self.rois.bodies[n]) for n in ROI_NAMES}

    def body_xy(self, roi: str) -> np.ndarray:
        """World xy of the mean position of an RoI's visible geoms (to choose frame anchors)."""
        geoms = _visible_geoms(self.model, self.rois.bodies[roi])
        return self.data.geom_xpos[geoms, :2].mean(axis=0)

    def close(self) -> None:
        for r in (self._renderer, self._seg):
            if r is not None:
                r.close()
        self._renderer = self._seg = None
        self.env.close()

    def __enter__(self) -> MetaWorldScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Scripted:
    def __init__(self, task: str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        self.policy = ENV_POLICY_MAP[f"{task}-v3"]()

    def __call__(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.asarray(self.policy.get_action(obs), dtype=np.float64)


class _Noisy(_Scripted):
    """The scripted policy with Gaussian action noise: partial successes (paper: D_PS)."""

    def __init__(self, task: str, sigma: float) -> None:
        super().__init__(task)
        self.sigma = sigma

    def __call__(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.clip(super().__call__(obs, rng) + rng.normal(0.0, self.sigma, 4), -1.0, 1.0)


def _random(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, 4)


def make_policy(task: str, kind: str, noise: float = 0.6) -> Any:
    """``scripted`` (Meta-World's policy), ``noisy`` (scripted + N(0, noise²) per action dim) or ``random``."""
    task = task.removesuffix("-v3")
    if kind == "scripted":
        return _Scripted(task)
    if kind == "noisy":
        return _Noisy(task, noise)
    if kind == "random":
        return _random
    raise ValueError(f"unknown policy {kind!r}; known: scripted, noisy, random")
