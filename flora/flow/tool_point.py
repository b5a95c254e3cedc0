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
it moves by the RoI's translation since t = 0 — the median displacement of its tracked points
from where each was seeded, over the points that agree with it within ``threshold`` (points
sliding off a closing finger do not). Translation only, on purpose: with a full rigid fit from a
few points on the wrist, a rotation error of a few degrees moved the tip, 10–15 cm away, by up to
25 cm (box_open view1); the translation model stayed within 3 cm of the true fingertip midpoint
there and within 1.3 cm from the default view. A gripper turning about its own axis (a bulb being
unscrewed) barely moves its tip, which sits on that axis.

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
    anchor: np.ndarray  # (M, 3) each of the RoI's M points minus the RoI's translation when it was seeded; NaN: unknown
    shift: np.ndarray  # (3,) the RoI's translation since t = 0
    visible: bool = True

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
    ) -> ToolPoint | None:
        """The tip of an RoI from its t = 0 surface ``region`` (P, 3; heights above the table
        ``region_heights``) and its seeded ``points`` (M, 3); None when no surface is next to a
        visible point (the flow then has no tip for this RoI)."""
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
        return cls(roi=roi, tip0=tip0, anchor=anchor, shift=np.zeros(3), visible=True)

    @property
    def position(self) -> np.ndarray:
        """(3,) camera-frame tip now."""
        return self.tip0 + self.shift

    def update(self, points: np.ndarray, visible: np.ndarray, reseeded: np.ndarray, threshold: float,
               min_visible: int) -> None:
        """One frame: the RoI's ``points`` (M, 3) and ``visible`` (M,) after gating, and which of them
        were just re-seeded (M,) bool; moves the tip and learns the new points' anchors."""
        known = visible & ~reseeded & np.isfinite(self.anchor).all(axis=1) & np.isfinite(points).all(axis=1)
        self.visible = False
        if known.sum() >= min_visible:
            moved = points[known] - self.anchor[known]
            median = np.median(moved, axis=0)
            agree = np.linalg.norm(moved - median, axis=1) <= threshold
            if agree.sum() >= min_visible:
                self.shift = np.median(moved[agree], axis=0)
                self.visible = True
        # New points (re-seeded, or seen for the first time) are anchored by the current translation;
        # a re-seeded point is a new point, whatever its slot held before.
        fresh = visible & np.isfinite(points).all(axis=1) & (reseeded | ~np.isfinite(self.anchor).all(axis=1))
        self.anchor[fresh] = points[fresh] - self.shift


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
