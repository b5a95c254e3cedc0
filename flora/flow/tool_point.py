"""The tool point: where a gripper touches things, carried by the motion of the points it tracks.

LK cannot hold a point on a finger a few pixels wide. Measured on box_open's scripted demos at
224×224 (``bench/flow_accuracy.py``, "fingers" column): from the default view about 9 % of the
gripper's visible points are on its fingers throughout; from ``view1`` (the camera 45° round) 31 %
at t = 0 and none by the end — they slide onto the wrist. The gripper's nearest point to the box
handle then stays 14 cm away while the fingers hold it, and a reward that asks the gripper to
reach the handle cannot see the reach.

So the flow adds one point to the gripper's RoI: its tip. At t = 0 it is the middle of the RoI's
lowest surface, a ``band`` thick above the table (a gripper above a tabletop reaches down:
its fingertips are its lowest part), among the pixels next to the RoI's tracked points: halfway
the centre of its extent along its principal axes (5th to 95th percentile), not its mean —
a camera that sees one fingertip better than the other pulls the mean toward it (box_open view1,
t = 0: the mean 2.7 cm from the true fingertip midpoint, the middle 0.8 cm; default view 0.5 and
0.2 cm). After that
it moves with the RoI's points: the motion they agree on since t = 0 — a translation plus a turn
about the table's normal — over the points that agree with it within ``threshold`` (points
sliding off a closing finger do not). Which motion: a small RANSAC, each hypothesis a turn angle
(the current one, none, and the angles that random pairs of points a lever apart have turned by),
its translation the median of what each point then says, its score the points within
``threshold``; the best is refined on its inliers (2-D Procrustes across the axis when they
spread a lever apart, the translation their median). Only the turn about the vertical, on purpose:
with a full 3-D rigid fit from a few points on the wrist, a tilt error of a few degrees moved the
tip, 10–15 cm below, by up to 25 cm (box_open view1); a turn about the vertical moves the tip only
by its horizontal offset from the points, and a wrist turning about its own axis (a bulb being
unscrewed, 0.25 rad a step) is what it must follow — translation alone read the wrist's points
circling the axis as the hand moving (bulb_unscrew default, seed 1: tip error median 4.1, p90
9.1 cm translation-only; 1.9 and 3.1 cm with the turn; ``bench/flow_accuracy.py``).
But where the wrist never turns the turn is noise — tracking jitter, points sliding over the hand,
fingers opening seen at a slant — and the hypotheses follow it: a Meta-World Sawyer, whose wrist
cannot turn, read 30–70° on button-press-topdown. Neither summing the turn frame to frame with a
dead band nor changing it only when it explains most of the motion fixed both: on bulb_unscrew
each read a half or less of the wrist's turn (the tracked points slide while it turns). So the turn
is asked for (``axis``; the generator's ``tool_turns``), not assumed.

The tip is ``visible`` when at least ``min_visible`` points agree on the translation; otherwise it
keeps its last position and says it is not visible, like every other point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["ToolPoint"]


@dataclass
class ToolPoint:
    """One RoI's tip (camera frame) and what it needs to follow the RoI (module doc)."""

    roi: int  # index of the RoI in the flow
    tip0: np.ndarray  # (3,) tip at t = 0
    anchor: np.ndarray  # (M, 3) each of the RoI's M points carried back to the RoI's t = 0 pose; NaN: unknown
    axis: np.ndarray | None  # (3,) unit table normal: the turn's axis direction; None: translation only
    shift: np.ndarray  # (3,) the RoI's translation since t = 0 (after its turn about the camera origin)
    turn: float = 0.0  # radians about ``axis`` since t = 0
    visible: bool = True
    lever: float = 0.01  # metres across the axis two points need to vote for a turn
    samples: int = 64  # point pairs drawn per frame for turn hypotheses

    @classmethod
    def start(
        cls,
        roi: int,
        region: np.ndarray,
        region_heights: np.ndarray,
        points: np.ndarray,
        visible: np.ndarray,
        band: float,
        near: float = 0.02,
        axis: np.ndarray | None = None,
    ) -> ToolPoint | None:
        """The tip of an RoI from its t = 0 surface ``region`` (P, 3; heights above the table
        ``region_heights``) and its seeded ``points`` (M, 3); None when no surface is next to a
        visible point (the flow then has no tip for this RoI). ``axis``: the table's normal, about
        which the RoI may turn (None: the tip follows the RoI's translation only)."""
        seen = visible & np.isfinite(points).all(axis=1)
        ok = np.isfinite(region).all(axis=1) & np.isfinite(region_heights)
        if not seen.any() or not ok.any():
            return None
        region, heights = region[ok], region_heights[ok]
        # Only the surface next to what is tracked: the RoI's box may hold a piece of something else.
        attached = cKDTree(points[seen]).query(region, k=1)[0] <= near
        if not attached.any():
            return None
        region, heights = region[attached], heights[attached]
        tip0 = _middle(region[heights <= heights.min() + band])
        anchor = np.where(seen[:, None], points, np.nan)
        unit = None if axis is None else np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        return cls(roi=roi, tip0=tip0, anchor=anchor, axis=unit, shift=np.zeros(3), visible=True)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) the RoI's turn since t = 0."""
        return self._rotation(self.turn)

    @property
    def position(self) -> np.ndarray:
        """(3,) camera-frame tip now."""
        return self.rotation @ self.tip0 + self.shift

    def update(self, points: np.ndarray, visible: np.ndarray, reseeded: np.ndarray, threshold: float,
               min_visible: int) -> None:
        """One frame: the RoI's ``points`` (M, 3) and ``visible`` (M,) after gating, and which of them
        were just re-seeded (M,) bool; moves the tip and learns the new points' anchors."""
        known = visible & ~reseeded & np.isfinite(self.anchor).all(axis=1) & np.isfinite(points).all(axis=1)
        self.visible = False
        if known.sum() >= min_visible:
            fit = self._fit(self.anchor[known], points[known], threshold, min_visible)
            if fit is not None:
                self.turn, self.shift = fit
                self.visible = True
        # New points (re-seeded, or seen for the first time) are anchored by the current motion;
        # a re-seeded point is a new point, whatever its slot held before.
        fresh = visible & np.isfinite(points).all(axis=1) & (reseeded | ~np.isfinite(self.anchor).all(axis=1))
        self.anchor[fresh] = (points[fresh] - self.shift) @ self.rotation  # R^T (p - shift)

    def _fit(self, anchor: np.ndarray, now: np.ndarray, threshold: float,
             min_visible: int) -> tuple[float, np.ndarray] | None:
        """(turn, shift) most of the points agree on (module doc), or None when fewer than
        ``min_visible`` agree on any."""
        turns = [self.turn]  # without an axis this stays 0: translation only
        if self.axis is not None:
            turns.append(0.0)
            across = _across(self.axis)
            a2, p2 = anchor @ across.T, now @ across.T
            rng = np.random.default_rng(len(anchor))  # deterministic: the same frame gives the same tip
            i, j = rng.integers(0, len(anchor), (2, self.samples))
            da, dp = a2[j] - a2[i], p2[j] - p2[i]
            apart = np.linalg.norm(da, axis=1) >= self.lever
            turns += list(np.arctan2(da[:, 0] * dp[:, 1] - da[:, 1] * dp[:, 0], (da * dp).sum(axis=1))[apart])
        rotations = np.stack([self._rotation(t) for t in turns])  # (H, 3, 3)
        said = now[None] - anchor @ rotations.transpose(0, 2, 1)  # (H, M, 3): each point's shift per turn
        agree = np.linalg.norm(said - np.median(said, axis=1, keepdims=True), axis=2) <= threshold
        best = int(np.argmax(agree.sum(axis=1)))  # the first of equals: the current turn, then none
        inliers = agree[best]
        if inliers.sum() < min_visible:
            return None
        turn = float(turns[best])
        if self.axis is not None:
            a2, p2 = a2[inliers], p2[inliers]
            centred = a2 - a2.mean(axis=0)
            if np.sqrt((centred**2).sum(axis=1).mean()) >= self.lever:  # spread enough to measure a turn
                h = centred.T @ (p2 - p2.mean(axis=0))
                turn = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
        shift = np.median(now[inliers] - anchor[inliers] @ self._rotation(turn).T, axis=0)
        return turn, shift

    def _rotation(self, turn: float) -> np.ndarray:
        return np.eye(3) if self.axis is None else _turn(self.axis, turn)


def _across(axis: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal e1, e2 across ``axis`` with e1 × e2 = axis (a turn by +θ about the axis is
    a rotation by +θ in these coordinates)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(axis, e1)])


def _turn(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _middle(surface: np.ndarray) -> np.ndarray:
    """The centre of a surface's box along its principal axes, robust to stray points (each axis
    from its 5th to its 95th percentile): between two fingertips however unevenly each is seen."""
    centre = surface.mean(axis=0)
    if len(surface) < 2:
        return centre
    axes = np.linalg.svd(surface - centre, full_matrices=False)[2]
    along = (surface - centre) @ axes.T  # (P, k) coordinates on the principal axes
    lo, hi = np.percentile(along, [5.0, 95.0], axis=0)
    return centre + ((lo + hi) / 2) @ axes
