"""Sim-only tooling around the flow: reference RoI specs and ground truth from the MuJoCo tasks.

Nothing here is used by the flow generator itself, which sees only images, depth and intrinsics.
This module reads the simulator's model and state — segmentation renders, body poses — to build
the reference spec of a sim task (``flora roi from-sim``) and to score tracked points against the
truth (``bench/flow_accuracy.py`` and the tests). It imports ``mujoco`` and :mod:`flora.sim`, so
:mod:`flora.flow` itself does not import it.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from flora.flow.camera import clean_depth
from flora.flow.roi import Box, RoiSpec

_GRIPPER_BODIES = ("panda0_link7", "panda0_leftfinger", "panda0_rightfinger")


@dataclass(frozen=True)
class SimRoi:
    """What one RoI of a sim task is made of: whole bodies and/or single geoms."""

    bodies: tuple[str, ...] = ()
    geoms: tuple[str, ...] = ()


@dataclass(frozen=True)
class SimTaskRois:
    """The RoIs of one sim task, in flow order, and the anchors of its canonical frame."""

    rois: dict[str, SimRoi]
    origin: str
    x_toward: str
    notes: str = ""
    moves_with: dict[str, str] | None = None  # RoI -> the RoI it is attached to at t=0
    snap_x: str = ""  # align x with the origin's top face: "edge", "short", "long" (flora.flow.canonical)
    fixed: tuple[str, ...] = ()  # RoIs that never move during an episode (RoiSpec.fixed)


# Per task: the gripper, the manipulated object and the target, as the paper names them. The
# frame origin is a part that does not move at t = 0 and whose top is seen whole from any view.
SIM_TASK_ROIS: dict[str, SimTaskRois] = {
    "box_open": SimTaskRois(
        rois={
            "gripper": SimRoi(bodies=_GRIPPER_BODIES),
            "handle": SimRoi(geoms=("box_bar", "box_post_l", "box_post_r")),
            "box": SimRoi(geoms=("box_base", "box_lid")),
        },
        origin="box:top",
        x_toward="handle:top",
        moves_with={"handle": "box"},
        snap_x="short",
        notes="origin: centre of the closed lid's top at t=0; x: along the lid's short side, toward the handle bar",
    ),
    "peg_insert": SimTaskRois(
        rois={
            "gripper": SimRoi(bodies=_GRIPPER_BODIES),
            "peg": SimRoi(bodies=("peg",)),
            "fixture": SimRoi(bodies=("peg_fixture",)),
        },
        origin="fixture:top",
        x_toward="peg:top",
        fixed=("fixture",),
        notes="origin: centre of the fixture's top (the hole) at t=0; x: toward the standing peg",
    ),
    "bulb_unscrew": SimTaskRois(
        rois={
            "gripper": SimRoi(bodies=_GRIPPER_BODIES),
            "bulb": SimRoi(bodies=("bulb",)),
            "socket": SimRoi(geoms=("bulb_socket", "bulb_collar")),
        },
        origin="bulb:top",
        x_toward="gripper:bottom",
        moves_with={"socket": "bulb"},
        fixed=("socket",),
        notes="origin: the top of the bulb (on the socket's axis) at t=0; x: toward the gripper's fingertips at t=0 "
        "(the bulb and socket are round, so the robot fixes the direction)",
    ),
}


def task_rois(task: str) -> SimTaskRois:
    try:
        return SIM_TASK_ROIS[task]
    except KeyError:
        raise ValueError(f"no RoI definition for sim task {task!r}; known: {', '.join(SIM_TASK_ROIS)}") from None


def true_frame_anchors(env) -> tuple[np.ndarray, np.ndarray]:
    """World positions (origin, x_toward) of what each task's canonical frame anchors on, read from
    the sim: the physical points the generator's image-based anchors estimate (the benchmark
    scores the estimated frame against the frame these define, z = world up)."""
    m, d = env.model, env.data
    name = env.task.name
    if name == "box_open":
        return d.geom_xpos[m.geom("box_lid").id].copy(), d.geom_xpos[m.geom("box_bar").id].copy()
    if name == "peg_insert":
        return d.xpos[m.body("peg_fixture").id].copy(), d.xpos[m.body("peg").id].copy()
    if name == "bulb_unscrew":
        tips = [d.site_xpos[m.site(s).id] for s in ("panda0_leftfinger_tip", "panda0_rightfinger_tip")]
        return d.xpos[m.body("bulb").id].copy(), np.mean(tips, axis=0)
    raise ValueError(f"no frame anchors for sim task {name!r}")


def world_frame(origin: np.ndarray, x_toward: np.ndarray) -> np.ndarray:
    """4x4 world pose of the canonical frame the anchors define (z up, origin on the table z = 0)."""
    o = np.array([origin[0], origin[1], 0.0])
    x = np.array([x_toward[0] - o[0], x_toward[1] - o[1], 0.0])
    x /= np.linalg.norm(x)
    z = np.array([0.0, 0.0, 1.0])
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = o
    return pose


class SegmentationRenderer:
    """Per-pixel geom ids of the env's camera (-1 where no geom is seen), for ground truth only."""

    def __init__(self, env) -> None:
        from flora.sim.franka import CAMERA_NAME

        self._model = env.model
        height, width = env.image_size
        self._renderer = mujoco.Renderer(env.model, height, width)
        self._renderer.enable_segmentation_rendering()
        self._camera = CAMERA_NAME

    def render(self, data: mujoco.MjData) -> np.ndarray:
        self._renderer.update_scene(data, camera=self._camera)
        seg = self._renderer.render()
        geom = seg[..., 0].astype(np.int64)
        geom[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return geom

    def close(self) -> None:
        # Close explicitly: a renderer left to the garbage collector after EGL is torn down at
        # interpreter exit raises noisily.
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> SegmentationRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def roi_geom_ids(model: mujoco.MjModel, roi: SimRoi) -> np.ndarray:
    """Geom ids belonging to a sim RoI."""
    ids = {model.geom(g).id for g in roi.geoms}
    body_ids = {model.body(b).id for b in roi.bodies}
    ids |= {g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in body_ids}
    return np.array(sorted(ids), dtype=np.int64)


def roi_masks(env, geom_map: np.ndarray) -> dict[str, np.ndarray]:
    """(H, W) bool mask per RoI of the env's task, from a segmentation render."""
    definition = task_rois(env.task.name)
    return {name: np.isin(geom_map, roi_geom_ids(env.model, roi)) for name, roi in definition.rois.items()}


def boxes_from_masks(masks: dict[str, np.ndarray], margin: float = 2.0, min_pixels: int = 4) -> dict[str, Box]:
    """Tight boxes (grown by ``margin`` pixels, clipped to the image) around each mask."""
    boxes = {}
    for name, mask in masks.items():
        vs, us = np.nonzero(mask)
        if len(us) < min_pixels:
            raise ValueError(f"RoI {name!r} covers {len(us)} pixels in the reference frame; it is not in view")
        h, w = mask.shape
        box = Box.from_points(np.stack([us, vs], axis=1).astype(float), margin=margin + 0.5)
        boxes[name] = box.clipped(w, h)
    return boxes


def reference_spec_from_sim(
    task: str, image_size: int | tuple[int, int] = 224, seed: int = 0, variant: str = "default"
) -> RoiSpec:
    """The RoI spec of a sim task from its reference frame: the first frame of ``seed`` in ``variant``,
    with boxes, per-RoI pixel labels and depth from the renderer."""
    from flora.sim import make_env

    definition = task_rois(task)
    env = make_env(task, variant, image_size=image_size)
    try:
        obs, _ = env.reset(seed=seed)
        with SegmentationRenderer(env) as seg:
            geom_map = seg.render(env.data)
        masks = roi_masks(env, geom_map)
        boxes = boxes_from_masks(masks)
    finally:
        env.close()
    names = list(definition.rois)
    labels = np.zeros(geom_map.shape, dtype=np.uint8)
    # Smallest mask last, so where RoI definitions overlap the more specific one keeps its pixels.
    for i in sorted(range(len(names)), key=lambda k: -int(masks[names[k]].sum())):
        labels[masks[names[i]]] = i + 1
    notes = (
        f"made by `flora roi from-sim` from {task}/{variant} seed {seed} at "
        f"{obs['rgb'].shape[1]}x{obs['rgb'].shape[0]}; {definition.notes}"
    )
    return RoiSpec.make(
        obs["rgb"],
        {n: boxes[n] for n in names},
        origin=definition.origin,
        x_toward=definition.x_toward,
        task=task,
        notes=notes,
        moves_with=definition.moves_with,
        snap_x=definition.snap_x,
        depth=clean_depth(obs["depth"], 0.05, 10.0),
        labels=labels,
        fixed=definition.fixed,
    )


class RigidPointTruth:
    """True world positions of points over time: each point rides rigidly on the body it was on.

    ``attach`` records, for points first seen at some frame, which body each lies on (from the
    segmentation under its pixel) and its position in that body's frame (from the true surface
    point at that pixel); ``positions`` then applies each body's current pose.
    """

    def __init__(self, model: mujoco.MjModel, n_points: int) -> None:
        self._model = model
        self.body = np.full(n_points, -1, dtype=np.int64)
        self.local = np.full((n_points, 3), np.nan)

    def attach(self, indices: np.ndarray, world_points: np.ndarray, geom_ids: np.ndarray, data: mujoco.MjData) -> None:
        indices = np.asarray(indices, dtype=np.int64)
        geom_ids = np.asarray(geom_ids, dtype=np.int64)
        bodies = np.where(geom_ids >= 0, self._model.geom_bodyid[np.clip(geom_ids, 0, None)], -1)
        self.body[indices] = bodies
        for k, i in enumerate(indices):
            b = bodies[k]
            if b < 0 or not np.all(np.isfinite(world_points[k])):
                self.local[i] = np.nan
                continue
            rot = data.xmat[b].reshape(3, 3)
            self.local[i] = rot.T @ (world_points[k] - data.xpos[b])

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        """(N, 3) true world positions (NaN for points on no body)."""
        out = np.full_like(self.local, np.nan)
        ok = self.body >= 0
        b = self.body[ok]
        rot = data.xmat[b].reshape(-1, 3, 3)
        out[ok] = np.einsum("nij,nj->ni", rot, self.local[ok]) + data.xpos[b]
        return out


class GroundTruthRelocator:
    """A relocator that reads the boxes off the sim's segmentation (an oracle, for benchmarks).

    Lets the tracking accuracy be measured on episodes whose first frame a real relocator could
    not place; results using it must say so.
    """

    def __init__(self, env, renderer: SegmentationRenderer) -> None:
        self._env = env
        self._renderer = renderer

    def relocate(self, spec: RoiSpec, rgb: np.ndarray, valid: np.ndarray | None = None):
        from flora.flow.relocate import RoiLocation

        masks = roi_masks(self._env, self._renderer.render(self._env.data))
        boxes = boxes_from_masks(masks)
        return {n: RoiLocation(n, boxes[n], 1.0, "ground_truth", None, mask=masks[n]) for n in spec.names}
