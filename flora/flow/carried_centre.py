"""An RoI's centre, carried from t = 0 by the motion of the RoI's own points.

The median of an RoI's visible points is the middle of the surfaces the camera sees, and those
change while the object moves: a peg standing on the table shows its side and top, the same peg
sunk into its hole only its top. Measured on peg_insert (session 8's flows): at rest the median
reads the peg's centre 6.7–8.7 cm above the table from the position2 and view1 cameras, 5.4–6.3 cm
from the default one (true 5.0 cm); inserted, every view sees only the top, so the peg's lift since
t = 0 read 0.1–1.3 cm from position2 against 2.2–4.4 cm from the default camera, and a reward
gated on "the peg rose" lost the successful episodes seen from there.

So the flow carries, per RoI, a centre found at t = 0 and moved since by what the RoI's points
say the RoI did. Each point has an anchor: its position when first seen, carried back to t = 0 by
the RoI's motion at that time (as :mod:`flora.flow.tool_point` does for the gripper's tip). The
points tracked now that have one are the voters; hidden, lost and just re-seeded points do not vote.
Where the voters move as one body — a rigid motion (Kabsch, refitted once without the points it
cannot explain) fits at least 80 % of them within 3× its median residual or 5 mm — the centre
moves as that body moves it. Otherwise (a gripper opening, an RoI on two things, too few voters
or all on a line to show a turn) it moves by the median of the voters' displacements from their
anchors; points sliding over a closing finger are outvoted then. With fewer than ``min_visible``
voters the centre keeps its last position, like any occluded point.

The rigid motion matters on a turning body (version 7). There a point's displacement grows with
its distance from the axis, so the median of the displacements is the displacement of whichever
point is the voters' median, and that changes as points are lost and re-seeded; worse, a point
re-seeded after a turn and carried back by the shift alone votes off by (I − R)(a − c) for a point
a from the middle c. Version 6 did both; a lever swung 90° with its points re-seeded on its outer
half at 45° left its centre 3.5 cm off (``test_carried_centre``).

At t = 0 the centre is the middle of the visible points' extent along each canonical axis (5th to
95th percentile), not their median: from any camera above the table an object's top is seen whole,
so the extent spans the object wherever the camera stands, while the median leans toward the faces
a camera sees most of (peg_insert, view1 against the default camera at the same scene, first 8
steps: peg 0.6 cm apart against 1.3 cm for the median, fixture 0.6 against 2.4 cm;
``bench/flow_accuracy.py``, "centre" and "centroid" rows).

Everything is in the canonical frame, which is fixed at t = 0.

Known limits (session 9). An RoI whose points are mostly on something else follows that: half of
bulb_unscrew's bulb points sit on the fingers, and its centre leaves with the hand (view1 against
default, 12.4 cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flora.flow.rigid import kabsch

__all__ = ["CarriedCentre"]


@dataclass
class CarriedCentre:
    """One RoI's carried centre (module doc); points are the RoI's, in the canonical frame."""

    centre0: np.ndarray  # (3,) the middle of the RoI's visible extent at t = 0
    anchor: np.ndarray  # (M, 3) each point's position carried back to t = 0; NaN: not seen yet
    shift: np.ndarray  # (3,) the RoI's motion since t = 0
    visible: bool = True

    @classmethod
    def start(cls, points: np.ndarray, visible: np.ndarray) -> CarriedCentre | None:
        """From the RoI's t = 0 ``points`` (M, 3) and ``visible`` (M,); None when none is visible."""
        seen = np.asarray(visible, dtype=bool) & np.isfinite(points).all(axis=1)
        if not seen.any():
            return None
        anchor = np.where(seen[:, None], points, np.nan)
        low, high = np.percentile(points[seen], [5.0, 95.0], axis=0)
        return cls(centre0=(low + high) / 2.0, anchor=anchor, shift=np.zeros(3))

    @property
    def position(self) -> np.ndarray:
        """(3,) the centre now."""
        return self.centre0 + self.shift

    def update(self, points: np.ndarray, visible: np.ndarray, reseeded: np.ndarray, min_visible: int) -> None:
        """One frame: the RoI's ``points`` (M, 3), ``visible`` (M,) and which were just re-seeded (M,)."""
        finite = np.isfinite(points).all(axis=1)
        anchored = np.isfinite(self.anchor).all(axis=1)
        voting = visible & finite & anchored & ~reseeded
        self.visible = bool(voting.sum() >= min_visible)
        motion = None
        if self.visible:
            motion = _rigid_motion(self.anchor[voting], points[voting])
            if motion is None:
                self.shift = np.median(points[voting] - self.anchor[voting], axis=0)
            else:
                rotation, translation = motion
                self.shift = rotation @ self.centre0 + translation - self.centre0
        # A re-seeded point is a new point whatever its slot held before: carried back to t = 0 by the
        # RoI's motion now — its rigid motion where the voters show one, else its shift.
        fresh = visible & finite & (reseeded | ~anchored)
        if motion is None:
            self.anchor[fresh] = points[fresh] - self.shift
        else:
            rotation, translation = motion
            self.anchor[fresh] = (points[fresh] - translation) @ rotation  # rotation⁻¹ = rotationᵀ


_MIN_FIT_POINTS = 8
_MIN_SPREAD = 0.01  # m: the voters' second-largest rms extent below which a turn is not observable
_TRIM_FLOOR = 0.005  # m: residuals this small are tracking noise and always kept
_MIN_INLIERS = 0.8  # of the voters: below that the RoI is not moving as one body


def _rigid_motion(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(R, t) with ``after ≈ before @ R.T + t`` — least squares (Kabsch) refitted once without the
    points it cannot explain — or None when the points cannot show a turn (too few, all along a
    line) or do not move as one body (under ``_MIN_INLIERS`` of them within the trimming bound)."""
    if len(before) < _MIN_FIT_POINTS:
        return None
    spread = np.linalg.svd(before - before.mean(axis=0), compute_uv=False)
    if spread[1] / np.sqrt(len(before)) < _MIN_SPREAD:
        return None
    rotation, translation = _fit(before, after)
    residual = np.linalg.norm(before @ rotation.T + translation - after, axis=1)
    keep = residual <= max(3.0 * float(np.median(residual)), _TRIM_FLOOR)
    if keep.sum() < max(_MIN_FIT_POINTS, _MIN_INLIERS * len(before)):
        return None
    rotation, translation = _fit(before[keep], after[keep])
    residual = np.linalg.norm(before @ rotation.T + translation - after, axis=1)
    if (residual <= max(3.0 * float(np.median(residual[keep])), _TRIM_FLOOR)).mean() < _MIN_INLIERS:
        return None
    return rotation, translation


def _fit(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rotation, translation = kabsch(before[None], after[None])
    return rotation[0], translation[0]
