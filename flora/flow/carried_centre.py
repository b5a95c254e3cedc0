"""An RoI's centre, carried from t = 0 by the motion of the RoI's own points.

The median of an RoI's visible points is the middle of the surfaces the camera sees, and those
change while the object moves: a peg standing on the table shows its side and top, the same peg
sunk into its hole only its top. Measured on peg_insert (session 8's flows): at rest the median
reads the peg's centre 6.7–8.7 cm above the table from the position2 and view1 cameras, 5.4–6.3 cm
from the default one (true 5.0 cm); inserted, every view sees only the top, so the peg's lift since
t = 0 read 0.1–1.3 cm from position2 against 2.2–4.4 cm from the default camera, and a reward
gated on "the peg rose" lost the successful episodes seen from there.

So the flow carries, per RoI, a centre found at t = 0 and moved since by what the RoI's points
say it moved: the median, over the points tracked now that were tracked before, of each point's
displacement from its anchor (its position when first seen, carried back to t = 0 by the motion
at that time, as :mod:`flora.flow.tool_point` does for the gripper's tip). A point hidden or lost
stops voting, a re-seeded one votes from the frame it appears; neither moves the centre. The median
of the displacements, not a rigid fit: for a rigid motion each point's displacement is linear in
its position, so their median is about the displacement of the points' middle — what a lid turning
about its hinge does to its centre — and points sliding over a closing finger are outvoted. With
fewer than ``min_visible`` points voting the centre keeps its last position, like any occluded point.

At t = 0 the centre is the middle of the visible points' extent along each canonical axis (5th to
95th percentile), not their median: from any camera above the table an object's top is seen whole,
so the extent spans the object wherever the camera stands, while the median leans toward the faces
a camera sees most of (peg_insert, view1 against the default camera at the same scene, first 8
steps: peg 0.6 cm apart against 1.3 cm for the median, fixture 0.6 against 2.4 cm;
``bench/flow_accuracy.py``, "centre" and "centroid" rows).

Everything is in the canonical frame, which is fixed at t = 0.

Known limits (session 9). An RoI whose points are mostly on something else follows that: half of
bulb_unscrew's bulb points sit on the fingers, and its centre leaves with the hand (view1 against
default, 12.4 cm). A re-seeded point is anchored as if its body had only translated, which is wrong
on a turning one: on Meta-World lever-pull, letting re-seeded points not vote at all (a scratch
probe) raised the ID reward rank from 0.68 to 0.84.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
        if self.visible:
            self.shift = np.median(points[voting] - self.anchor[voting], axis=0)
        # A re-seeded point is a new point whatever its slot held before: anchored by today's motion.
        fresh = visible & finite & (reseeded | ~anchored)
        self.anchor[fresh] = points[fresh] - self.shift
