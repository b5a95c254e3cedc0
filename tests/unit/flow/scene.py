"""Builders for the flow tests: a synthetic RGB-D tabletop seen by a camera looking straight down.

The table is a textured plane at ``TABLE_DEPTH``; each object is a textured square whose top is
``height`` metres above the table (so its depth is ``TABLE_DEPTH - height``). Objects move by
whole or fractional pixels; the exact metric position of every object pixel is known, which is
what the tests check the flow against.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from flora.flow.camera import CameraIntrinsics
from flora.flow.relocate import RoiLocation
from flora.flow.roi import Box, RoiSpec

WIDTH, HEIGHT = 192, 160
K = CameraIntrinsics(fx=200.0, fy=200.0, cx=(WIDTH - 1) / 2, cy=(HEIGHT - 1) / 2, width=WIDTH, height=HEIGHT)
TABLE_DEPTH = 1.0
STEP_NS = 100_000_000


def texture(shape: tuple[int, int], seed: int, blur: float = 1.5) -> np.ndarray:
    """A smooth random texture (H, W, 3) uint8 around one colour, like a real object's: the
    brightness pattern gives LK and SIFT corners everywhere, the colour says which object it is."""
    rng = np.random.default_rng(seed)
    fields = [cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), blur) for _ in range(3)]
    fields = [f / (np.abs(f).max() + 1e-6) for f in fields]
    hue, sat, val = rng.uniform(0, 180), rng.uniform(120, 220), rng.uniform(110, 170)
    hsv = np.stack(
        [
            np.mod(hue + 6 * fields[0], 180),
            np.clip(sat + 30 * fields[1], 0, 255),
            np.clip(val + 80 * fields[2], 0, 255),
        ],
        axis=2,
    ).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


@dataclass
class SquareObject:
    name: str
    u: float  # top-left corner, pixels
    v: float
    size: int
    height: float  # metres above the table
    seed: int
    tex: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.tex = texture((self.size, self.size), self.seed)

    @property
    def box(self) -> Box:
        return Box(self.u, self.v, self.size, self.size)

    def depth(self) -> float:
        return TABLE_DEPTH - self.height


@dataclass
class Scene:
    objects: list[SquareObject]
    table_seed: int = 7
    table: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.table = texture((HEIGHT, WIDTH), self.table_seed, blur=2.0)

    def render(self, hidden: tuple[str, ...] = (), holes: list[Box] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(rgb, depth) with the objects at their current places; ``hidden`` objects are left out
        (the table shows there), ``holes`` are boxes of missing depth (NaN)."""
        rgb = self.table.copy()
        depth = np.full((HEIGHT, WIDTH), TABLE_DEPTH, dtype=np.float32)
        for obj in self.objects:
            if obj.name in hidden:
                continue
            # Sub-pixel placement: warp the texture by a translation onto the frame.
            m = np.array([[1.0, 0.0, obj.u], [0.0, 1.0, obj.v]])
            tex = cv2.warpAffine(obj.tex, m, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR)
            cover = cv2.warpAffine(
                np.ones((obj.size, obj.size), np.float32), m, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR
            )
            inside = cover > 0.5
            rgb[inside] = tex[inside]
            depth[inside] = obj.depth()
        for hole in holes or []:
            b = hole.clipped(WIDTH, HEIGHT)
            depth[int(b.y) : int(b.y + b.h), int(b.x) : int(b.x + b.w)] = np.nan
        return rgb, depth

    def get(self, name: str) -> SquareObject:
        return next(o for o in self.objects if o.name == name)

    def spec(self, origin: str = "target", x_toward: str = "object", margin: float = 3.0) -> RoiSpec:
        rgb, depth = self.render()
        return RoiSpec.make(
            rgb,
            {o.name: o.box.expanded(margin) for o in self.objects},
            origin=origin,
            x_toward=x_toward,
            task="synthetic",
            depth=depth,
        )


def two_object_scene() -> Scene:
    """A 'target' and an 'object', both textured squares standing clear of each other."""
    return Scene([SquareObject("target", 30, 40, 40, 0.08, seed=1), SquareObject("object", 110, 70, 36, 0.05, seed=2)])


def object_centre_camera(obj: SquareObject) -> np.ndarray:
    """Camera-frame 3D centre of an object's top face."""
    c = np.array([obj.u + (obj.size - 1) / 2.0, obj.v + (obj.size - 1) / 2.0])
    z = obj.depth()
    return np.array([(c[0] - K.cx) * z / K.fx, (c[1] - K.cy) * z / K.fy, z])


def slide_object(gen, scene: Scene, name: str, steps: int = 7):
    """Move ``name`` 2 px right and 1 px down a frame for ``steps`` frames through ``gen``; returns
    the last flow and the object's true motion in the generator's canonical frame."""
    obj = scene.get(name)
    start_cam = object_centre_camera(obj)
    for t in range(1, steps + 1):
        obj.u += 2
        obj.v += 1
        flow = gen.step(*scene.render(), t * STEP_NS)
    return flow, gen.canonical_frame.rotation.T @ (object_centre_camera(obj) - start_cam)


class BoxRelocator:
    """A stand-in relocator that returns given boxes (for tests about what happens after relocation)."""

    def __init__(self, boxes: dict[str, Box]) -> None:
        self.boxes = boxes

    def relocate(self, spec: RoiSpec, rgb: np.ndarray, valid: np.ndarray | None = None) -> dict[str, RoiLocation]:
        return {n: RoiLocation(n, self.boxes[n], 1.0, "given", None) for n in spec.names}
