"""The Flow-Generator (paper IV-A): RGB-D frames in, the motion flow o_t out.

One :class:`FlowGenerator` per camera stream; the online tracker node and the offline bag replay
(``flora flow extract``) both call exactly this::

    gen = FlowGenerator(RoiSpec.load("box_open.roi.yaml"))
    flow0 = gen.start(rgb, depth, intrinsics, stamp_ns)    # first frame of an episode
    flow_t = gen.step(rgb, depth, stamp_ns)                # every later frame

``start`` fits the table plane, relocates the spec's RoIs (raising ``RelocationError`` when it
cannot), samples keypoints inside each RoI on the objects — on the object's own pixels when the
relocator carried the spec's reference labels, else on everything above the table in the box,
never on the table — builds the canonical frame (:mod:`flora.flow.canonical`) and starts the
tracker. ``step`` tracks, lifts, gates and re-seeds. Both return a :class:`MotionFlow` in the
canonical frame, with one fixed number of points per RoI for the whole episode. The tracker sees
the colour image with the table blanked out (``suppress_table``): the table is static and known
from t = 0, and without its texture an LK window on an object's outline follows the object.

The RoI named ``tool_roi`` (the gripper) gets one more point after its tracked ones: its tip,
found at t = 0 and carried by the RoI's translation (and, with ``tool_turns``, its turn about the
table's normal; :mod:`flora.flow.tool_point`), because LK cannot hold a point on a finger a few
pixels wide; ``tool_point_index`` says where it is. Every RoI also gets a carried centre
(``MotionFlow.centres``, :mod:`flora.flow.carried_centre`): the middle of its t = 0 extent moved by what its
points say it moved, so which surfaces the camera sees does not move it.

Per point, ``visible`` is True when the point was tracked in this frame with a depth reading and
passed the gates. A point that is not visible keeps its last known position (never a made-up
one), so an occluded or lost RoI keeps its last known place and says so (``roi_summaries``).

Gates (why a tracked point can still be dropped): its depth is missing (NaN/0 pixels); it moved
faster than ``max_speed`` since it was last seen (a jump onto another surface); it lies on the
table plane (it slid off its object onto the background); it is far from the rest of its RoI; it
jumped toward the camera more than the rest of its RoI (onto an occluder passing in front); or its motion
over the last ``rigidity_window`` frames disagrees with the rigid motion most of its RoI shares
(it slid onto an occluding gripper or a neighbouring object). A point lost for
``reseed_after`` frames is re-seeded inside the RoI's current extent — the box around its visible
points — on pixels above the table that are close in 3D to the RoI, of the RoI's own colours and not
next to another RoI's points; where there is room for only some of the lost points, those re-seed (a
gripper closing on a peg). An RoI's own colours are those of its t = 0 mask without the outline (a thin
handle's outline is half lid), less any colour another RoI has far more of (``colour_ownership``): else
an occluded handle's points re-seed onto the lid behind it, and its centre goes with them. A point seen
again after ``reseed_after`` frames lost — LK carried it meanwhile, often along the occluder — is a new
point to its RoI's carried centre: re-anchored, not voting with its old anchor; and the centre holds while
fewer than ``centre_min_voters`` of the RoI's points vote. An RoI with fewer than
``min_visible`` points left waits to be seen again, except the tool RoI: a gripper moves on its own, so
it is searched for in the box where it was last seen (on Meta-World peg-insert-side, rotated 30°, every
gripper point slid onto the peg it held, and the gripper stayed lost for the rest of the episode).

Fixed RoIs (``RoiSpec.fixed``: a fixture, a socket, a Meta-World task's static base): their points
keep their t = 0 positions and their carried centre stays where it started; only their visibility
is tracked. Tracking one can only add error, and an arm passing in front of it added a lot: on
Meta-World peg-insert-side the red arm hid the box, the box's points slid onto the arm's red links,
which the colour gate cannot tell from the box face, and its centre drifted 27 cm.

Frames out of order: a stamp that is not later than the last one raises :class:`StaleFrameError`
and changes nothing, so a caller can log it and go on with the next frame (the node drops it, the
bag replay counts and skips it). Depth is float metres (NaN or 0 for no reading) or uint16
millimetres, aligned to the colour image.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import pairwise

import cv2
import numpy as np
from scipy.ndimage import maximum_filter

from flora.flow.camera import CameraIntrinsics, clean_depth, lift, lift_image, project
from flora.flow.canonical import CanonicalFrame, Plane, build_frame, fit_plane
from flora.flow.carried_centre import CarriedCentre
from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import Relocator, RoiLocation, SiftRelocator, check_rgb
from flora.flow.rigid import kabsch
from flora.flow.roi import Box, RoiSpec, pixel_owner
from flora.flow.tool_point import ToolPoint
from flora.flow.tracker import LKTracker, PointTracker, RgbdFrame, TrackState


class FlowError(RuntimeError):
    """The flow cannot be started or continued on this input (the message says which RoI or why)."""


class StaleFrameError(FlowError):
    """A frame whose stamp is not later than the last processed one; it was ignored."""


GENERATOR_VERSION = 10
"""Bumped when the generator's output changes for the same input and config, so caches of its flows
(:mod:`flora.eval.flow_cache`) know theirs are stale. 2: the tool point; 3: its tip at t = 0 is the
middle of the lowest surface, not its mean; 4: the tip follows the RoI's turn about the table's normal; 5: only
with ``tool_turns`` (off by default: version 3's tip); 6: each RoI's carried centre; 7: a centre moves by
its RoI's rigid motion where one fits, and re-seeded points are carried back by it; 8: lost points
re-seed where there is room for only some of them, and a wholly lost tool RoI is searched for where it
was last seen; 9: the spec's fixed RoIs keep their t = 0 points and centre (the bump also retires flows
cached from specs made before RoIs could be fixed); 10: an RoI's colours are those of its mask less the outline,
less the colours another RoI has far more of, and a point seen again after ``reseed_after`` frames lost is a
new point to its carried centre, and a carried centre moves only while a quarter of its RoI's points vote."""


@dataclass(frozen=True)
class FlowConfig:
    """Parameters of the Flow-Generator; every field is a node parameter and a CLI option."""

    points_per_roi: int = 32  # keypoints tracked per RoI, fixed for the episode
    min_points_per_roi: int = 3  # fewer trackable pixels than this at t=0 is an error
    min_depth: float = 0.1  # metres; readings outside [min_depth, max_depth] are no reading
    max_depth: float = 4.0
    plane_threshold: float = 0.008  # RANSAC inlier distance of the table plane, metres
    plane_stride: int = 4  # fit the plane on every n-th pixel (enough points, a fraction of the cost)
    min_height: float = 0.006  # a point must be this far above the table to be on an object
    anchor_band: float = 0.006  # thickness of the top/bottom band that anchors the frame, metres
    min_anchor_separation: float = 0.02  # the frame's origin and x anchors must be this far apart
    seed_quality: float = 0.01  # goodFeaturesToTrack quality level for seeding
    max_speed: float = 1.5  # m/s; a faster apparent jump means the point left its surface
    extent_margin: float = 0.03  # metres beyond the RoI's t=0 radius (x1.5) a point may stray
    min_visible: int = 3  # an RoI with fewer visible points is reported not visible
    # An RoI's carried centre moves only while at least this share of its points vote (and ``min_visible``):
    # the few left when an arm hides most of an RoI are the ones along the arm's outline, which LK drags.
    centre_min_voters: float = 0.25
    # Occlusion gate: a point that came toward the camera this much more than the rest of its RoI
    # since it was last seen has moved onto something in front of it (metres; 0: off).
    occlusion_depth_jump: float = 0.008
    # Colour gate: a tracked point, or a candidate for re-seeding, must show a colour its RoI's
    # object had at t=0: an HSV histogram bin holding at least this fraction of the fullest bin's
    # pixels (0: off). Stops points moving from an orange peg onto a white finger, or re-seeds
    # landing on the black socket under a yellow bulb.
    min_colour_share: float = 0.05
    # ... and a colour another RoI has far more of is that RoI's: a bin is an RoI's own only where its
    # share of the RoI's pixels is at least this times every other RoI's share (0: off).
    colour_ownership: float = 0.25
    # Rigidity gate: within an RoI, a point whose motion over the last ``rigidity_window`` frames
    # disagrees by more than ``rigidity_threshold`` metres with the RoI's dominant rigid motion
    # has slid onto another surface (an occluding gripper, a neighbouring object). Only applied
    # when that motion explains at least ``rigidity_min_inliers`` of the RoI's points (0: off).
    rigidity_window: int = 3
    rigidity_threshold: float = 0.012
    rigidity_min_inliers: float = 0.5
    reseed_after: int = 2  # frames a point may stay lost before it is re-seeded
    reseed_box_margin: float = 4.0  # pixels around the visible points' box searched for new seeds
    reseed_exclusion_px: int = 3  # new seeds stay this far (pixels) from other RoIs' visible points
    # The tool point (flora.flow.tool_point): the flow adds the tip of this RoI — a gripper's
    # fingertips, which LK cannot follow on its own — carried by the RoI's translation; the tip
    # at t = 0 is the middle of its lowest surface, ``tool_band`` metres thick ("": no tool point).
    tool_roi: str = "gripper"
    tool_band: float = 0.01
    # And by its turn about the table's normal, for a task whose wrist turns (unscrewing). Off by
    # default: where the wrist never turns, the turn read from tracked points is noise that adds up
    # (a Meta-World Sawyer 30-70 degrees round on button-press-topdown; flora.flow.tool_point).
    tool_turns: bool = False
    # Track on the colour image with the table blanked out (it is known from t=0 and static): an
    # LK window straddling an object's outline then follows the object, not the table behind it.
    suppress_table: bool = True
    seed: int = 0  # random seed of the sampling (the flow of a frame sequence is deterministic)

    def __post_init__(self) -> None:
        # Node parameters and CLI options arrive as user input: refuse nonsense before a frame is seen.
        if self.points_per_roi < 1 or self.min_points_per_roi < 1 or self.min_visible < 1:
            raise ValueError("FlowConfig: points_per_roi, min_points_per_roi and min_visible must be >= 1")
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError(f"FlowConfig: need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if self.plane_stride < 1 or self.reseed_after < 1 or self.rigidity_window < 0:
            raise ValueError("FlowConfig: plane_stride and reseed_after must be >= 1, rigidity_window >= 0")
        if min(self.plane_threshold, self.min_height, self.anchor_band, self.max_speed, self.tool_band) <= 0:
            raise ValueError(
                "FlowConfig: plane_threshold, min_height, anchor_band, max_speed and tool_band must be > 0"
            )


@dataclass(frozen=True)
class RoiSummary:
    """Robust per-RoI quantities of one flow frame (canonical frame, metres).

    ``centroid`` (the median) is what most programs want; it leans toward the faces the camera
    sees. ``centre``, the middle of the robust extent, leans much less: from any camera above the
    table an object's top is seen whole, so its extent along x and y spans the whole object.
    """

    name: str
    centroid: np.ndarray  # median of the visible points; of the last known positions when none is
    centre: np.ndarray  # (low + high) / 2
    spread: float  # median distance of those points from the centroid
    low: np.ndarray  # per-axis 5th percentile
    high: np.ndarray  # per-axis 95th percentile
    n_visible: int
    n_points: int
    visible: bool  # at least ``min_visible`` points were tracked in this frame


def summarize_points(name: str, points: np.ndarray, visible: np.ndarray, min_visible: int = 3) -> RoiSummary:
    """The :class:`RoiSummary` of one RoI's points ``(n, 3)`` and visibility flags ``(n,)``."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    visible = np.asarray(visible, dtype=bool).reshape(-1)
    use = points[visible] if visible.sum() >= min_visible else points
    if len(use) == 0:
        nan3 = np.full(3, np.nan)
        return RoiSummary(name, nan3, nan3, float("nan"), nan3, nan3, 0, len(points), False)
    c = np.median(use, axis=0)
    low, high = np.percentile(use, 5, axis=0), np.percentile(use, 95, axis=0)
    return RoiSummary(
        name=name,
        centroid=c,
        centre=(low + high) / 2.0,
        spread=float(np.median(np.linalg.norm(use - c, axis=1))),
        low=low,
        high=high,
        n_visible=int(visible.sum()),
        n_points=len(points),
        visible=bool(visible.sum() >= min_visible),
    )


def roi_summaries(flow: MotionFlow, min_visible: int = 3) -> dict[str, RoiSummary]:
    """Median centroid, extent centre, spread and extent of each RoI; an RoI with too few visible
    points reports its last known position (the flow keeps it) with ``visible=False``."""
    return {n: summarize_points(n, flow.roi_points(n), flow.roi_visible(n), min_visible) for n in flow.names}


@dataclass
class _Episode:
    """Everything the generator holds between frames of one episode."""

    intrinsics: CameraIntrinsics
    plane: Plane
    frame: CanonicalFrame
    rois: dict[str, RoiLocation]
    roi_of_point: np.ndarray  # (N,) RoI index of each point
    radius: np.ndarray  # (R,) t=0 3D radius of each RoI's points
    xyz: np.ndarray  # (N, 3) last known camera-frame position
    seen_ns: np.ndarray  # (N,) stamp at which each point was last seen
    lost_for: np.ndarray  # (N,) consecutive frames not visible
    visible: np.ndarray  # (N,) visible in the last frame
    uv: np.ndarray  # (N, 2) last tracked pixel
    stamp_ns: int
    ray_dot_normal: np.ndarray  # (H, W) n . ray(u, v): height = depth * this + plane offset
    colour_share: np.ndarray  # (R, bins) each RoI's t=0 colour histogram, its fullest bin = 1
    step: int = 0
    history: list[np.ndarray] = field(default_factory=list)  # past (N, 3) positions, NaN where unseen
    seeded_at: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    reseeded: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # (N,) bool: points seen again in this frame after ``reseed_after`` or more frames lost. LK carried
    # them on meanwhile, often along the occluder, so their past says nothing about the RoI's motion:
    # like re-seeded points they are new points (re-anchored, not voting) for the carried centre and tip.
    returned: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    tool: ToolPoint | None = None  # the tool RoI's tip, added to the flow after that RoI's points
    # The tool RoI's visible points' pixels and 3D median in the last frame it had ``min_visible`` of
    # them: where it is searched for new seeds once wholly lost.
    tool_last_seen: tuple[np.ndarray, np.ndarray] | None = None
    centres: list[CarriedCentre | None] | None = None  # per RoI, in the canonical frame; None before t = 0's flow
    fixed_points: np.ndarray | None = None  # (N, 3) the t = 0 flow's points: the spec's fixed RoIs keep theirs

    def tool_index(self) -> int | None:
        """Where the tool point sits in the flow (right after its RoI's tracked points); None: no tool point."""
        if self.tool is None:
            return None
        return int(np.flatnonzero(self.roi_of_point == self.tool.roi)[-1]) + 1

    def external(self, idx: np.ndarray) -> np.ndarray:
        """Tracked-point indices as flow indices (the tool point shifts those after it by one)."""
        at = self.tool_index()
        idx = np.asarray(idx, dtype=np.int64)
        return idx if at is None else idx + (idx >= at)

    def renewed(self) -> np.ndarray:
        """(N,) bool: the tracked points that are new points in this frame (re-seeded, or back after a long loss)."""
        out = np.zeros(len(self.roi_of_point), dtype=bool)
        out[self.reseeded] = True
        if len(self.returned) == len(out):
            out |= self.returned
        return out

    def with_tool(self, values: np.ndarray, tool_value) -> np.ndarray:
        """A per-tracked-point array with the tool point's entry inserted where the flow has it."""
        at = self.tool_index()
        return values.copy() if at is None else np.insert(values, at, tool_value, axis=0)


class FlowGenerator:
    """Relocate, seed and canonicalise at t = 0; track, lift, gate and re-seed after (module doc)."""

    def __init__(
        self,
        spec: RoiSpec,
        config: FlowConfig | None = None,
        relocator: Relocator | None = None,
        tracker: PointTracker | None = None,
    ) -> None:
        self.spec = spec
        self.config = config or FlowConfig()
        if self.config.tool_roi in spec.fixed:
            raise FlowError(f"the tool RoI {self.config.tool_roi!r} moves by definition; it cannot be one of the "
                            f"spec's fixed RoIs {list(spec.fixed)}")
        self.relocator = relocator or SiftRelocator()
        self.tracker = tracker or LKTracker()
        self._episode: _Episode | None = None

    # --- read-only views (nodes publish RoiArray from ``rois``; benches read the rest) ----------
    @property
    def started(self) -> bool:
        return self._episode is not None

    def _ep(self) -> _Episode:
        if self._episode is None:
            raise FlowError("the flow generator has no episode: call start() on the first frame")
        return self._episode

    @property
    def rois(self) -> dict[str, RoiLocation]:
        """The RoIs relocated on the episode's first frame."""
        return dict(self._ep().rois)

    @property
    def canonical_frame(self) -> CanonicalFrame:
        return self._ep().frame

    @property
    def plane(self) -> Plane:
        return self._ep().plane

    @property
    def step_index(self) -> int:
        """Frames processed since ``start`` (0 after start)."""
        return self._ep().step

    @property
    def point_pixels(self) -> np.ndarray:
        """(N, 2) last tracked pixel of every point of the flow (the tool point's: its projection)."""
        ep = self._ep()
        tool = None if ep.tool is None else project(ep.tool.position[None], ep.intrinsics)[0]
        return ep.with_tool(ep.uv, tool)

    @property
    def point_camera_xyz(self) -> np.ndarray:
        """(N, 3) last known camera-frame position of every point of the flow."""
        ep = self._ep()
        return ep.with_tool(ep.xyz, None if ep.tool is None else ep.tool.position)

    @property
    def tool_point_index(self) -> int | None:
        """Index of the tool point in the flow's points (None: this flow has none)."""
        return self._ep().tool_index()

    @property
    def seeded_at(self) -> np.ndarray:
        """(N,) step at which each point was (re-)seeded: a point's identity starts there."""
        ep = self._ep()
        return ep.with_tool(ep.seeded_at, 0)

    @property
    def reseeded(self) -> np.ndarray:
        """Flow indices of the points re-seeded by the last ``step``."""
        ep = self._ep()
        return ep.external(ep.reseeded)

    def summaries(self) -> dict[str, RoiSummary]:
        return roi_summaries(self._flow(), self.config.min_visible)

    # --- input checks ------------------------------------------------------------------------------
    def _inputs(self, rgb: np.ndarray, depth: np.ndarray, k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        rgb = check_rgb(rgb)
        k.check_image(rgb, "colour frame")
        depth = np.asarray(depth)
        k.check_image(depth, "depth frame")
        return rgb, clean_depth(depth, self.config.min_depth, self.config.max_depth)

    # --- t = 0 -------------------------------------------------------------------------------------
    def relocate(self, rgb: np.ndarray, depth: np.ndarray, intrinsics) -> dict[str, RoiLocation]:
        """The spec's RoIs in this frame, found exactly as ``start`` finds them (table fit, then the
        relocator on the pixels above the table); raises RelocationError. The ``roi`` node calls
        this and sends the result to a tracker, which passes it to ``start(..., rois=...)``."""
        k = CameraIntrinsics.from_any(intrinsics)
        rgb, depth = self._inputs(rgb, depth, k)
        _, above = self._table(depth, k)
        return self.relocator.relocate(self.spec, rgb, above)

    def _table(self, depth: np.ndarray, k: CameraIntrinsics) -> tuple[Plane, np.ndarray]:
        """The table plane and the (H, W) mask of pixels above it with depth."""
        points, _ = lift_image(depth, k, stride=self.config.plane_stride)
        plane = fit_plane(points, self.config.plane_threshold)
        return plane, self._above_table(depth, k, plane)

    def _given_rois(self, rois: Mapping[str, RoiLocation], k: CameraIntrinsics) -> dict[str, RoiLocation]:
        """RoIs relocated elsewhere (the ``roi`` node): every spec RoI, boxes in the image, masks its size."""
        missing = [n for n in self.spec.names if n not in rois]
        if missing:
            raise FlowError(f"given RoIs lack {missing} of the spec's {list(self.spec.names)}")
        out = {}
        for name in self.spec.names:
            loc = rois[name]
            if loc.box.clipped(k.width, k.height) is None:
                raise FlowError(f"given RoI {name!r}: box {loc.box.as_list()} lies outside the "
                                f"{k.width}x{k.height} image")
            if loc.mask is not None and loc.mask.shape != (k.height, k.width):
                raise FlowError(f"given RoI {name!r}: mask is {loc.mask.shape}, the image {(k.height, k.width)}")
            out[name] = loc
        return out

    def start(self, rgb: np.ndarray, depth: np.ndarray, intrinsics, stamp_ns: int,
              rois: Mapping[str, RoiLocation] | None = None) -> MotionFlow:
        """Begin an episode on its first frame (any previous episode is dropped). ``rois``: the
        RoIs already relocated on this frame (by :meth:`relocate`, in another process); without
        them the generator relocates itself."""
        cfg = self.config
        k = CameraIntrinsics.from_any(intrinsics)
        rgb, depth = self._inputs(rgb, depth, k)
        plane, above = self._table(depth, k)
        rois = self.relocator.relocate(self.spec, rgb, above) if rois is None else self._given_rois(rois, k)
        boxes = {n: rois[n].box for n in self.spec.names}
        names, owner = pixel_owner(boxes, k.width, k.height)
        rng = np.random.default_rng(cfg.seed)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        uv_all, roi_idx, dense = [], [], {}
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        colour_share = np.zeros((len(names), int(np.prod(_COLOUR_BINS))))
        colour_fraction = np.zeros_like(colour_share)
        object_masks = {n: rois[n].mask for n in names if rois[n].mask is not None}
        for i, name in enumerate(names):
            mask = (owner == i) & above
            if name in object_masks:
                # The relocator knows the object's own pixels: seed there, off the other RoIs' objects;
                # the box decides only when the carried mask barely overlaps what is above the table.
                on_object = object_masks[name] & above
                for other, m in object_masks.items():
                    if other != name:
                        on_object &= ~m
                if on_object.sum() >= max(cfg.min_points_per_roi, cfg.points_per_roi // 4):
                    mask = on_object
            n_pix = int(mask.sum())
            if n_pix < cfg.min_points_per_roi:
                raise FlowError(
                    f"RoI {name!r}: {n_pix} pixels above the table with depth inside its relocated box "
                    f"{boxes[name].as_list()} (need {cfg.min_points_per_roi})"
                )
            uv = _sample_points(gray, mask, cfg.points_per_roi, cfg.seed_quality, rng)
            bins = _colour_bin(hsv[_inner(mask)])
            counts = np.bincount(bins, minlength=colour_share.shape[1]).astype(float)
            colour_fraction[i] = counts / max(counts.sum(), 1.0)
            # A colour next to one the object has counts as the object's (lighting shifts colours
            # by a bin): the histogram is dilated by one hue bin each way (hue wraps around). Not in
            # saturation or value, which is what tells grey metal from a black socket.
            counts = _dilate_hue(counts)
            colour_share[i] = counts / max(counts.max(), 1.0)  # relative to the commonest colour
            uv_all.append(uv)
            roi_idx.append(np.full(len(uv), i))
            # The frame anchors look at the RoI's whole object: its own pixels plus those of RoIs
            # attached to it (moved by the same transform, they fill the gap a handle leaves in a
            # lid's mask); other heights are dropped by the anchor's layer choice.
            region = mask
            if name in object_masks:
                family = {name} | {c for c, p in self.spec.moves_with.items() if p == name}
                region = np.zeros_like(mask)
                for other, m in object_masks.items():
                    if other in family:
                        region |= m
                for other, m in object_masks.items():
                    if other not in family:
                        region &= ~m  # e.g. a gripper finger in front of the handle
                region &= above
            vs, us = np.nonzero(region)
            dense[name] = lift(np.stack([us, vs], axis=1).astype(float), depth[vs, us], k)
        colour_share = _own_colours(colour_share, colour_fraction, cfg.colour_ownership)
        frame = build_frame(self.spec.frame, plane, dense, cfg.anchor_band, cfg.min_anchor_separation)
        uv0 = np.concatenate(uv_all)
        roi_of_point = np.concatenate(roi_idx)
        vs, us = np.mgrid[0 : k.height, 0 : k.width]
        ray_dot_normal = (
            plane.normal[0] * (us - k.cx) / k.fx + plane.normal[1] * (vs - k.cy) / k.fy + plane.normal[2]
        ).astype(np.float32)
        rgbd = RgbdFrame(self._for_tracking(rgb, depth, ray_dot_normal, plane), depth, int(stamp_ns))
        state = self.tracker.start(rgbd, uv0, k)
        visible = state.visible.copy()
        xyz = np.where(visible[:, None], state.xyz, np.nan)
        radius = np.zeros(len(names))
        for i in range(len(names)):
            p = xyz[(roi_of_point == i) & visible]
            if len(p):
                radius[i] = float(np.max(np.linalg.norm(p - np.median(p, axis=0), axis=1)))
        self._episode = _Episode(
            intrinsics=k,
            plane=plane,
            frame=frame,
            rois=rois,
            roi_of_point=roi_of_point,
            radius=radius,
            xyz=xyz,
            seen_ns=np.full(len(uv0), int(stamp_ns), dtype=np.int64),
            lost_for=np.where(visible, 0, 1).astype(np.int64),
            visible=visible,
            uv=state.uv.copy(),
            stamp_ns=int(stamp_ns),
            ray_dot_normal=ray_dot_normal,
            colour_share=colour_share,
            seeded_at=np.zeros(len(uv0), dtype=np.int64),
            reseeded=np.zeros(0, dtype=np.int64),
            history=[xyz.copy()],
        )
        self._remember_tool_extent(self._episode)
        if cfg.tool_roi in names:
            ti = list(names).index(cfg.tool_roi)
            members = roi_of_point == ti
            region = dense[cfg.tool_roi]
            with np.errstate(invalid="ignore"):
                heights = plane.height(region)
            self._episode.tool = ToolPoint.start(ti, region, heights, xyz[members], visible[members], cfg.tool_band,
                                                 axis=plane.normal if self.config.tool_turns else None)
        return self._flow(carry=True)

    # --- t > 0 -------------------------------------------------------------------------------------
    def step(self, rgb: np.ndarray, depth: np.ndarray, stamp_ns: int) -> MotionFlow:
        """Track one more frame of the episode; raises StaleFrameError (and ignores the frame) when
        ``stamp_ns`` is not later than the last frame's."""
        ep = self._ep()
        stamp_ns = int(stamp_ns)
        if stamp_ns <= ep.stamp_ns:
            raise StaleFrameError(
                f"frame stamp {stamp_ns} ns is not after the last frame's {ep.stamp_ns} ns "
                f"({(stamp_ns - ep.stamp_ns) / 1e6:+.1f} ms); frame ignored"
            )
        rgb, depth = self._inputs(rgb, depth, ep.intrinsics)
        rgbd = RgbdFrame(self._for_tracking(rgb, depth, ep.ray_dot_normal, ep.plane), depth, stamp_ns)
        state = self.tracker.step(rgbd)
        ok = self._gate(ep, state, stamp_ns, rgb)
        ep.step += 1
        ep.stamp_ns = stamp_ns
        self._commit(ep, state, ok, stamp_ns)
        ep.reseeded = self._reseed(ep, rgbd, rgb)
        if ep.tool is not None:
            members = ep.roi_of_point == ep.tool.roi
            fresh = ep.renewed()
            ep.tool.update(ep.xyz[members], ep.visible[members], fresh[members], self.config.rigidity_threshold,
                           self.config.min_visible)
        return self._flow(carry=True)

    def _gate(self, ep: _Episode, state: TrackState, stamp_ns: int, rgb: np.ndarray) -> np.ndarray:
        """Which tracked points to believe (module docstring, "Gates")."""
        cfg = self.config
        ok = state.visible.copy()
        xyz = state.xyz
        ok &= np.isfinite(xyz).all(axis=1)
        # Speed since the point was last seen (a point just re-found after a gap may have moved).
        dt = np.maximum((stamp_ns - ep.seen_ns) / 1e9, 1e-3)
        known = np.isfinite(ep.xyz).all(axis=1)
        jump = np.linalg.norm(np.where(known[:, None], xyz - ep.xyz, 0.0), axis=1)
        ok &= ~known | (jump <= cfg.max_speed * dt + 0.01)
        ok &= ep.plane.height(np.where(np.isfinite(xyz), xyz, 0.0)) >= 0.5 * cfg.min_height
        # Far from the rest of its RoI: measured from the median of the points that pass so far.
        for i in range(len(ep.radius)):
            members = ep.roi_of_point == i
            sel = members & ok
            if sel.sum() < cfg.min_visible:
                continue
            centre = np.median(xyz[sel], axis=0)
            limit = 1.5 * ep.radius[i] + cfg.extent_margin
            ok[members] &= np.linalg.norm(xyz[members] - centre, axis=1) <= limit
        if cfg.occlusion_depth_jump > 0:
            ok &= ~self._occluded(ep, xyz, ok)
        if cfg.min_colour_share > 0:
            ok &= self._colour_ok(ep, state.uv, rgb)
        if cfg.rigidity_window > 0 and len(ep.history) > cfg.rigidity_window:
            past = ep.history[-1 - cfg.rigidity_window]
            rng = np.random.default_rng(cfg.seed + ep.step)
            for i in range(len(ep.radius)):
                idx = np.flatnonzero((ep.roi_of_point == i) & ok & np.isfinite(past).all(axis=1))
                if len(idx) < 4:
                    continue
                inliers = rigid_inliers(past[idx], xyz[idx], cfg.rigidity_threshold, rng)
                if inliers.mean() >= cfg.rigidity_min_inliers:
                    ok[idx[~inliers]] = False
        return ok

    def _colour_ok(self, ep: _Episode, uv: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        """(N,) bool: the pixels around each point (3x3: a point on an outline may round onto the
        background) include a colour its RoI had at t=0."""
        h, w = rgb.shape[:2]
        offsets = np.array([(du, dv) for dv in (-1, 0, 1) for du in (-1, 0, 1)])
        iu = np.clip(np.rint(uv[:, 0]).astype(int)[:, None] + offsets[None, :, 0], 0, w - 1)
        iv = np.clip(np.rint(uv[:, 1]).astype(int)[:, None] + offsets[None, :, 1], 0, h - 1)
        hsv = cv2.cvtColor(rgb[iv, iu], cv2.COLOR_RGB2HSV)  # (N, 9, 3)
        share = ep.colour_share[ep.roi_of_point[:, None], _colour_bin(hsv).reshape(len(uv), 9)]
        return (share >= self.config.min_colour_share).any(axis=1)

    def _occluded(self, ep: _Episode, xyz: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """(N,) bool: points that came toward the camera by ``occlusion_depth_jump`` more than the
        rest of their RoI since they were last seen — something passed in front of them (a closing
        gripper) and LK, which happily follows an occluder, moved onto it."""
        cfg = self.config
        out = np.zeros(len(xyz), dtype=bool)
        dz = xyz[:, 2] - ep.xyz[:, 2]  # camera-frame depth change; negative: toward the camera
        for i in range(len(ep.radius)):
            idx = np.flatnonzero((ep.roi_of_point == i) & ok & np.isfinite(dz))
            if len(idx) < cfg.min_visible:
                continue
            out[idx] = (np.median(dz[idx]) - dz[idx]) > cfg.occlusion_depth_jump
        return out

    def _commit(self, ep: _Episode, state: TrackState, ok: np.ndarray, stamp_ns: int) -> None:
        seen = np.where(ok[:, None], state.xyz, np.nan)
        ep.history.append(seen)
        del ep.history[: -1 - max(self.config.rigidity_window, 0)]
        ep.xyz[ok] = state.xyz[ok]
        ep.seen_ns[ok] = stamp_ns
        ep.uv[ok] = state.uv[ok]
        ep.visible = ok
        ep.returned = ok & (ep.lost_for >= self.config.reseed_after)
        ep.lost_for = np.where(ok, 0, ep.lost_for + 1)
        self._remember_tool_extent(ep)

    def _remember_tool_extent(self, ep: _Episode) -> None:
        if self.config.tool_roi not in self.spec.names:
            return
        vis = (ep.roi_of_point == self.spec.names.index(self.config.tool_roi)) & ep.visible
        if vis.sum() >= self.config.min_visible:
            ep.tool_last_seen = (ep.uv[vis].copy(), np.median(ep.xyz[vis], axis=0))

    def _reseed(self, ep: _Episode, rgbd: RgbdFrame, rgb: np.ndarray) -> np.ndarray:
        """Replace points lost for ``reseed_after`` frames with new seeds inside their RoI's current
        extent (the tool RoI's last seen one when it is wholly lost), as many as there is room for;
        returns the replaced indices."""
        cfg = self.config
        due = np.flatnonzero(ep.lost_for >= cfg.reseed_after)
        if len(due) == 0:
            return np.zeros(0, dtype=np.int64)
        k = ep.intrinsics
        rng = np.random.default_rng(cfg.seed + ep.step)
        replaced_idx, replaced_uv = [], []
        for i in np.unique(ep.roi_of_point[due]):
            members = ep.roi_of_point == i
            vis = members & ep.visible
            if vis.sum() >= cfg.min_visible:
                extent_uv, centre = ep.uv[vis], np.median(ep.xyz[vis], axis=0)
            elif self.spec.names[i] == cfg.tool_roi and ep.tool_last_seen is not None:
                # Wholly lost (a gripper whose points all slid onto the peg it holds): search where
                # it was last seen, or it would stay lost for the rest of the episode.
                extent_uv, centre = ep.tool_last_seen
            else:
                continue  # too few points to say where it is now: it keeps its last known place until seen again
            lost = due[ep.roi_of_point[due] == i]
            box = Box.from_points(extent_uv, margin=cfg.reseed_box_margin).clipped(k.width, k.height)
            if box is None:
                continue
            x0, y0 = int(box.x), int(box.y)
            x1, y1 = int(np.ceil(box.x + box.w)), int(np.ceil(box.y + box.h))
            sub_depth = rgbd.depth[y0:y1, x0:x1]
            vs, us = np.mgrid[y0:y1, x0:x1]
            pts = lift(np.stack([us.ravel(), vs.ravel()], axis=1).astype(float), sub_depth.ravel(), k)
            limit = 1.5 * ep.radius[i] + cfg.extent_margin
            with np.errstate(invalid="ignore"):
                good = (
                    np.isfinite(pts).all(axis=1)
                    & (ep.plane.height(pts) >= cfg.min_height)
                    & (np.linalg.norm(pts - centre, axis=1) <= limit)
                )
            # Everything in the box's own coordinates: only the box is converted and searched.
            mask = good.reshape(sub_depth.shape)
            # Keep new seeds off the pixels the RoI's visible points already hold, and away from
            # other RoIs' visible points (a gripper closing on the object is inside its extent too).
            held = np.rint(ep.uv[vis]).astype(int) - np.array([x0, y0])
            inside = (held[:, 0] >= 0) & (held[:, 0] < x1 - x0) & (held[:, 1] >= 0) & (held[:, 1] < y1 - y0)
            mask[held[inside, 1], held[inside, 0]] = False
            others = np.rint(ep.uv[~members & ep.visible]).astype(int) - np.array([x0, y0])
            r = cfg.reseed_exclusion_px
            near = (
                (others[:, 0] >= -r)
                & (others[:, 0] < x1 - x0 + r)
                & (others[:, 1] >= -r)
                & (others[:, 1] < y1 - y0 + r)
            )
            if near.any():
                taken = np.zeros(mask.shape, np.uint8)
                pts_in = others[near]
                ok_in = (pts_in[:, 0] >= 0) & (pts_in[:, 0] < x1 - x0) & (pts_in[:, 1] >= 0) & (pts_in[:, 1] < y1 - y0)
                taken[pts_in[ok_in, 1], pts_in[ok_in, 0]] = 1
                if r > 0:
                    taken = cv2.dilate(taken, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
                mask &= taken == 0
            if mask.sum() < min(len(lost), cfg.min_visible):
                continue
            crop = np.ascontiguousarray(rgb[y0:y1, x0:x1])
            if cfg.min_colour_share > 0:
                bins = _colour_bin(cv2.cvtColor(crop, cv2.COLOR_RGB2HSV).reshape(-1, 3)).reshape(mask.shape)
                mask &= ep.colour_share[i][bins] >= cfg.min_colour_share
                if mask.sum() < min(len(lost), cfg.min_visible):
                    continue
            gray = cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)
            uv = _sample_points(gray, mask, len(lost), cfg.seed_quality, rng) + np.array([x0, y0])
            if len(uv) < len(lost):
                lost = lost[: len(uv)]
            replaced_idx.append(lost)
            replaced_uv.append(uv[: len(lost)])
        if not replaced_idx:
            return np.zeros(0, dtype=np.int64)
        idx = np.concatenate(replaced_idx)
        state = self.tracker.replace(idx, np.concatenate(replaced_uv), rgbd)
        ok = state.visible[idx] & np.isfinite(state.xyz[idx]).all(axis=1)
        idx_ok = idx[ok]
        ep.xyz[idx_ok] = state.xyz[idx_ok]
        ep.uv[idx_ok] = state.uv[idx_ok]
        ep.seen_ns[idx_ok] = rgbd.stamp_ns
        ep.visible[idx_ok] = True
        ep.lost_for[idx_ok] = 0
        ep.seeded_at[idx_ok] = ep.step
        # A re-seeded point is a new point: its slot's past belongs to the one it replaced.
        for past in ep.history[:-1]:
            past[idx] = np.nan
        ep.history[-1][idx] = np.where(ok[:, None], state.xyz[idx], np.nan)
        return idx_ok

    # --- output ------------------------------------------------------------------------------------
    def _for_tracking(self, rgb: np.ndarray, depth: np.ndarray, ray_dot_normal: np.ndarray, plane: Plane) -> np.ndarray:
        """The colour image the tracker sees: table pixels set to one grey (``suppress_table``).
        Pixels without depth are left alone: nothing says they are table."""
        if not self.config.suppress_table:
            return rgb
        # OpenCV for the whole-frame work (numpy's boolean indexing cost ~4 ms at 640x480):
        # height = depth * (n . ray) + offset, and NaN compares false, so holes are kept.
        height = cv2.multiply(depth, ray_dot_normal)
        table = cv2.compare(height, float(self.config.min_height - plane.offset), cv2.CMP_LT)
        keep = cv2.cvtColor(~table, cv2.COLOR_GRAY2RGB)
        return cv2.bitwise_or(cv2.bitwise_and(rgb, keep), cv2.cvtColor(table & 127, cv2.COLOR_GRAY2RGB))

    def _above_table(self, depth: np.ndarray, k: CameraIntrinsics, plane: Plane) -> np.ndarray:
        vs, us = np.mgrid[0 : k.height, 0 : k.width]
        pts = lift(np.stack([us.ravel(), vs.ravel()], axis=1).astype(float), depth.ravel(), k)
        with np.errstate(invalid="ignore"):
            return (plane.height(pts) >= self.config.min_height).reshape(depth.shape) & np.isfinite(depth)

    def _flow_points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The flow's (N, 3) canonical points, (N,) visibility and (R,) counts, the tool point included."""
        ep = self._ep()
        names = self.spec.names
        counts = np.bincount(ep.roi_of_point, minlength=len(names))
        xyz = ep.xyz
        # Points never seen (no depth at t=0) have no position at all: put them at their RoI's
        # median so a consumer reading every point never meets NaN; they stay not visible.
        if not np.isfinite(xyz).all():
            xyz = xyz.copy()
            for i in range(len(names)):
                members = ep.roi_of_point == i
                bad = members & ~np.isfinite(xyz).all(axis=1)
                if bad.any():
                    good = xyz[members & ~bad]
                    xyz[bad] = np.median(good, axis=0) if len(good) else ep.frame.origin
        visible = ep.visible
        if ep.tool is not None:
            counts[ep.tool.roi] += 1  # counts is bincount's own array
            xyz, visible = ep.with_tool(xyz, ep.tool.position), ep.with_tool(visible, ep.tool.visible)
        return ep.frame.to_canonical(xyz), visible.copy(), counts

    def _carry_centres(self, points: np.ndarray, visible: np.ndarray, counts: np.ndarray) -> None:
        """Start (t = 0) or move (t > 0) each RoI's carried centre (:mod:`flora.flow.carried_centre`)
        from the flow's points, visibility and counts (``_flow_points``)."""
        ep = self._ep()
        offsets = np.concatenate([[0], np.cumsum(counts)])
        if ep.centres is None:
            ep.centres = [CarriedCentre.start(points[a:b], visible[a:b]) for a, b in pairwise(offsets)]
            return
        fresh = ep.with_tool(ep.renewed(), False)
        for name, centre, (a, b) in zip(self.spec.names, ep.centres, pairwise(offsets), strict=True):
            if centre is not None and name not in self.spec.fixed:
                voters = max(self.config.min_visible, int(np.ceil(self.config.centre_min_voters * (b - a))))
                centre.update(points[a:b], visible[a:b], fresh[a:b], voters)

    def _flow(self, carry: bool = False) -> MotionFlow:
        """The flow of the current frame; ``carry``: first move the carried centres by this frame
        (``start`` and ``step``, once per frame; ``summaries`` only reads)."""
        ep = self._ep()
        points, visible, counts = self._flow_points()
        if carry:
            self._carry_centres(points, visible, counts)
        if self.spec.fixed:
            if ep.fixed_points is None:
                ep.fixed_points = points.copy()
            on_fixed = np.repeat(np.isin(self.spec.names, self.spec.fixed), counts)  # per flow point
            points[on_fixed] = ep.fixed_points[on_fixed]
        nan = np.full(3, np.nan)
        return MotionFlow(
            names=self.spec.names,
            counts=counts,
            points=points,
            visible=visible,
            canonical_frame_id=ep.frame.frame_id,
            centres=np.stack([nan if c is None else c.position for c in ep.centres]),
        )


# HSV histogram bins (hue, saturation, value): coarse enough for lighting to change, fine enough to
# tell a yellow bulb from a black socket or a white finger.
_COLOUR_BINS = np.array([12, 4, 4])


def _inner(mask: np.ndarray, min_kept: float = 0.25) -> np.ndarray:
    """``mask`` less its outline (one pixel) where that keeps ``min_kept`` of it: an outline pixel mixes the
    object's colour with what is behind it, and a mask carried from the reference may be off by a pixel."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return inner if inner.sum() >= min_kept * mask.sum() else mask


def _dilate_hue(counts: np.ndarray) -> np.ndarray:
    """A colour histogram (bins,) with each bin raised to its largest neighbour one hue bin either way."""
    return maximum_filter(counts.reshape(tuple(_COLOUR_BINS)), size=(3, 1, 1), mode="wrap").ravel()


def _own_colours(share: np.ndarray, fraction: np.ndarray, ownership: float) -> np.ndarray:
    """``share`` (R, bins) without the colours another RoI owns: bin b stays RoI i's only where the fraction of
    i's pixels in b is at least ``ownership`` times another RoI's (hue-dilated, as the gate is) fraction in b,
    for every other RoI (0: keep all). ``fraction`` is each RoI's plain histogram over its pixels.

    A small RoI's mask takes in its neighbour's colour along its outline (box_open's 168-pixel handle
    mask had the lid's blue at 5-10 % of its commonest yellow), and the hue dilation lends it the colours
    next to its own (the handle's yellow lent it the box's red); a gate that accepts those lets the RoI's
    lost points re-seed onto the neighbour. With the gripper over the handle, every handle point moved
    onto the lid within 4 frames and its centre 8 cm with them (RLPD's training episodes, session 16).
    Where two RoIs share a colour, both keep it."""
    if ownership <= 0 or len(share) < 2:
        return share
    spread = np.stack([_dilate_hue(f) for f in fraction])
    out = share.copy()
    for i in range(len(share)):
        rivals = np.delete(spread, i, axis=0).max(axis=0)
        out[i, fraction[i] < ownership * rivals] = 0.0
    return out


def _colour_bin(hsv: np.ndarray) -> np.ndarray:
    """Histogram bin of each HSV pixel (..., 3) uint8 (OpenCV: hue 0-179); low-saturation pixels
    share hue bin 0, since their hue is noise."""
    hsv = np.asarray(hsv).reshape(-1, 3).astype(np.int64)
    s_bin = np.minimum(hsv[:, 1] * _COLOUR_BINS[1] // 256, _COLOUR_BINS[1] - 1)
    h_bin = np.where(s_bin == 0, 0, np.minimum(hsv[:, 0] * _COLOUR_BINS[0] // 180, _COLOUR_BINS[0] - 1))
    v_bin = np.minimum(hsv[:, 2] * _COLOUR_BINS[2] // 256, _COLOUR_BINS[2] - 1)
    return (h_bin * _COLOUR_BINS[1] + s_bin) * _COLOUR_BINS[2] + v_bin


def rigid_inliers(
    a: np.ndarray, b: np.ndarray, threshold: float, rng: np.random.Generator, hypotheses: int = 32
) -> np.ndarray:
    """(N,) bool: which point pairs ``a -> b`` (N, 3) agree, within ``threshold``, with the rigid
    motion most of them share (RANSAC over 3-point Kabsch fits, refitted on the best inliers)."""
    n = len(a)
    idx = np.argpartition(rng.random((hypotheses, n)), 3, axis=1)[:, :3]  # 3 distinct points each
    rot, trans = kabsch(a[idx], b[idx])  # (H, 3, 3), (H, 3)
    pred = np.einsum("hij,nj->hni", rot, a) + trans[:, None, :]
    counts = (np.linalg.norm(pred - b[None], axis=2) < threshold).sum(axis=1)
    best = int(np.argmax(counts))
    inliers = np.linalg.norm(pred[best] - b, axis=1) < threshold
    if inliers.sum() >= 3:
        rot, trans = kabsch(a[inliers][None], b[inliers][None])
        inliers = np.linalg.norm(a @ rot[0].T + trans[0] - b, axis=1) < threshold
    return inliers


def _sample_points(gray: np.ndarray, mask: np.ndarray, n: int, quality: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` pixels in ``mask`` (fewer if it holds fewer): corners first (what LK tracks best),
    then random mask pixels to fill up, spread out by a minimum distance from the mask's size."""
    vs, us = np.nonzero(mask)
    n_pix = len(us)
    n = min(n, n_pix)
    if n <= 0:
        return np.zeros((0, 2))
    # Work on the mask's bounding box only: corner detection over a whole 640x480 frame for a
    # few re-seeds would cost more than the tracking itself.
    x0, x1, y0, y1 = us.min(), us.max() + 1, vs.min(), vs.max() + 1
    sub = np.ascontiguousarray(mask[y0:y1, x0:x1]).astype(np.uint8) * 255
    min_dist = max(1.0, 0.5 * np.sqrt(n_pix / n))
    corners = None
    if sub.shape[0] >= 3 and sub.shape[1] >= 3:
        corners = cv2.goodFeaturesToTrack(
            np.ascontiguousarray(gray[y0:y1, x0:x1]),
            maxCorners=n,
            qualityLevel=quality,
            minDistance=min_dist,
            mask=sub,
            blockSize=3,
        )
    picked = np.zeros((0, 2)) if corners is None else corners.reshape(-1, 2).astype(np.float64) + np.array([x0, y0])
    if len(picked) < n:
        free = np.ones(n_pix, dtype=bool)
        if len(picked):
            taken = np.zeros(mask.shape, dtype=bool)
            ip = np.rint(picked).astype(int)
            taken[np.clip(ip[:, 1], 0, mask.shape[0] - 1), np.clip(ip[:, 0], 0, mask.shape[1] - 1)] = True
            free = ~taken[vs, us]
        choice = rng.permutation(np.flatnonzero(free))[: n - len(picked)]
        picked = np.vstack([picked, np.stack([us[choice], vs[choice]], axis=1).astype(np.float64)])
    return picked[:n]
