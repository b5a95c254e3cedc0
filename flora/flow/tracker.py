"""3D point trackers: follow query points through an RGB-D stream, in the camera frame.

:class:`PointTracker` is the interface the flow generator drives, one frame at a time. The
default, :class:`LKTracker`, tracks pixels with pyramidal Lucas-Kanade and lifts them to 3D with
the aligned depth. A learned 3D tracker (TAPIP3D, CoTracker3 in online mode, ...) plugs in by
implementing the same three methods around its model, with weights the user has on disk; the
generator does the rest (seeding, re-seeding, outlier gates, the canonical frame). Trackers must
not read anything but the frames they are given.

Contract: ``start`` sets the query points at the first frame; ``step`` returns, for the same
points in the same order, their pixel position, camera-frame 3D position and a visibility flag
(False: occluded, lost or without depth — the position is then undefined and the generator
keeps the last known one); ``replace`` swaps some points for new queries on the current frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from flora.flow.camera import CameraIntrinsics, lift, sample_depth


@dataclass(frozen=True)
class RgbdFrame:
    """One aligned RGB-D frame: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres with NaN
    for no reading, and the camera stamp in nanoseconds."""

    rgb: np.ndarray
    depth: np.ndarray
    stamp_ns: int


@dataclass(frozen=True)
class TrackState:
    """Tracker output for N points: ``uv`` (N, 2) pixels, ``xyz`` (N, 3) camera frame metres,
    ``visible`` (N,) bool. Rows that are not visible carry no meaning."""

    uv: np.ndarray
    xyz: np.ndarray
    visible: np.ndarray


@runtime_checkable
class PointTracker(Protocol):
    """What the flow generator needs from a 3D point tracker."""

    def start(self, frame: RgbdFrame, uv: np.ndarray, intrinsics: CameraIntrinsics) -> TrackState:
        """Begin tracking the query pixels ``uv`` (N, 2) of the first frame."""
        ...

    def step(self, frame: RgbdFrame) -> TrackState:
        """Track every point into the next frame."""
        ...

    def replace(self, indices: np.ndarray, uv: np.ndarray, frame: RgbdFrame) -> TrackState:
        """Swap points ``indices`` for new queries ``uv`` on ``frame`` (the frame of the last
        ``step``); returns the full state after the swap."""
        ...


@dataclass(frozen=True)
class LKConfig:
    """Pyramidal Lucas-Kanade with a forward-backward check, and the depth lookup after it."""

    window: int = 15  # side of the LK window, pixels (odd)
    levels: int = 3  # pyramid levels above the image (4 scales): large motions at 640x480
    iterations: int = 30
    epsilon: float = 0.01
    # A point is lost when tracking it back from the new frame lands further than this from where
    # it started (pixels). NOTES.md: 3-8% of edge points drift onto the background without it.
    fb_threshold: float = 1.0
    min_eigen_threshold: float = 1e-4  # OpenCV's test for a window without texture
    forward_backward: bool = True  # off only to measure what the check costs
    # Depth of a point may change by at most this much per frame before it counts as a jump onto
    # another surface (metres): 0.2 m/s objects at 10 Hz move 2 cm; the margin absorbs noise.
    max_depth_jump: float = 0.05


class LKTracker:
    """Pyramidal LK on grey images + forward-backward check, lifted with the aligned depth."""

    def __init__(self, config: LKConfig | None = None) -> None:
        self.config = config or LKConfig()
        c = self.config
        self._lk = {
            "winSize": (c.window, c.window),
            "maxLevel": c.levels,
            "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, c.iterations, c.epsilon),
            "minEigThreshold": c.min_eigen_threshold,
        }
        self._gray: np.ndarray | None = None
        self._k: CameraIntrinsics | None = None
        self._uv = np.zeros((0, 2))
        self._z = np.zeros(0)
        self._state: TrackState | None = None

    @staticmethod
    def _grey(rgb: np.ndarray) -> np.ndarray:
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)

    def _lift(self, uv: np.ndarray, depth: np.ndarray, reference_z: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        z = sample_depth(depth, uv, reference_z, self.config.max_depth_jump)
        return lift(uv, z, self._k), np.isfinite(z)

    def start(self, frame: RgbdFrame, uv: np.ndarray, intrinsics: CameraIntrinsics) -> TrackState:
        self._k = intrinsics
        self._gray = self._grey(frame.rgb)
        self._uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2).copy()
        xyz, ok = self._lift(self._uv, frame.depth, None)
        self._z = xyz[:, 2].copy()
        self._state = TrackState(self._uv.copy(), xyz, ok)
        return self._state

    def step(self, frame: RgbdFrame) -> TrackState:
        if self._gray is None:
            raise RuntimeError("LKTracker.step before start")
        gray = self._grey(frame.rgb)
        n = len(self._uv)
        if n == 0:
            self._gray = gray
            self._state = TrackState(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, dtype=bool))
            return self._state
        p0 = self._uv.astype(np.float32).reshape(-1, 1, 2)
        p1, status, _ = cv2.calcOpticalFlowPyrLK(self._gray, gray, p0, None, **self._lk)
        ok = status.reshape(-1).astype(bool)
        if self.config.forward_backward:
            back, status_b, _ = cv2.calcOpticalFlowPyrLK(gray, self._gray, p1, None, **self._lk)
            fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
            ok &= status_b.reshape(-1).astype(bool) & (fb < self.config.fb_threshold)
        uv = p1.reshape(-1, 2).astype(np.float64)
        h, w = gray.shape
        ok &= (
            np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        )
        xyz, has_depth = self._lift(uv, frame.depth, self._z)
        ok &= has_depth
        # A lost point stays where it was last seen, so a brief occlusion can still recover it.
        self._uv = np.where(ok[:, None], uv, self._uv)
        self._z = np.where(ok, xyz[:, 2], self._z)
        self._gray = gray
        self._state = TrackState(self._uv.copy(), xyz, ok)
        return self._state

    def replace(self, indices: np.ndarray, uv: np.ndarray, frame: RgbdFrame) -> TrackState:
        if self._state is None:
            raise RuntimeError("LKTracker.replace before start")
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        new_uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        xyz, ok = self._lift(new_uv, frame.depth, None)
        self._uv[idx] = new_uv
        self._z[idx] = xyz[:, 2]
        state_uv, state_xyz, state_vis = self._state.uv.copy(), self._state.xyz.copy(), self._state.visible.copy()
        state_uv[idx], state_xyz[idx], state_vis[idx] = new_uv, xyz, ok
        self._state = TrackState(state_uv, state_xyz, state_vis)
        return self._state
