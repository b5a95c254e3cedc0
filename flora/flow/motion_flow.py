"""The motion flow o_t: tracked 3D keypoints grouped by region of interest.

This is the only view of the world a potential program gets: no pixels, no simulator state.
Points are in metres, in the canonical object-centric frame named by ``canonical_frame_id``.

A flow may also carry one ``centre`` per RoI: where the middle of the RoI's t = 0 extent has moved to, carried
by the motion of the RoI's own points (:mod:`flora.flow.carried_centre`). Which of an object's
surfaces a camera sees changes as the object moves (a peg sinking into its hole shows only its top),
and the median of the visible points moves with that; the carried centre does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MotionFlow:
    """Keypoints of every RoI at one frame, grouped by RoI in the order of ``names``.

    ``points`` is (N, 3) float, ``visible`` is (N,) bool, and ``counts[i]`` points belong to
    ``names[i]``; ``sum(counts) == N``. ``centres`` is None or (R, 3) float, one row per RoI (a NaN
    row: that RoI has none).
    """

    names: tuple[str, ...]
    counts: np.ndarray
    points: np.ndarray
    visible: np.ndarray
    canonical_frame_id: str = "object"
    centres: np.ndarray | None = None
    _offsets: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        counts = np.asarray(self.counts, dtype=np.int64).reshape(-1)
        points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        visible = np.asarray(self.visible, dtype=bool).reshape(-1)
        if len(names) != len(counts):
            raise ValueError(f"MotionFlow: {len(names)} names but {len(counts)} counts")
        if len(set(names)) != len(names):
            raise ValueError(f"MotionFlow: duplicate RoI names in {names}")
        if np.any(counts < 0):
            raise ValueError("MotionFlow: negative point count")
        if int(counts.sum()) != len(points):
            raise ValueError(f"MotionFlow: counts sum to {int(counts.sum())} but there are {len(points)} points")
        if len(visible) != len(points):
            raise ValueError(f"MotionFlow: {len(visible)} visibility flags for {len(points)} points")
        if self.centres is not None:
            centres = np.asarray(self.centres, dtype=np.float64)
            if centres.shape != (len(names), 3):
                raise ValueError(f"MotionFlow: centres must be ({len(names)}, 3), got {centres.shape}")
            object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "visible", visible)
        object.__setattr__(self, "_offsets", np.concatenate([[0], np.cumsum(counts)]))

    @classmethod
    def from_groups(
        cls,
        groups: dict[str, np.ndarray],
        visible: dict[str, np.ndarray] | None = None,
        canonical_frame_id: str = "object",
        centres: dict[str, np.ndarray] | None = None,
    ) -> MotionFlow:
        """Build from ``{roi_name: (n_i, 3) points}``; every point visible unless ``visible`` says
        otherwise; ``centres`` (``{roi_name: (3,)}``) for the RoIs that carry one."""
        names = tuple(groups)
        arrays = [np.asarray(groups[n], dtype=np.float64).reshape(-1, 3) for n in names]
        flags = [
            np.ones(len(a), dtype=bool) if visible is None else np.asarray(visible[n], dtype=bool)
            for n, a in zip(names, arrays, strict=True)
        ]
        return cls(
            names=names,
            counts=np.array([len(a) for a in arrays], dtype=np.int64),
            points=np.concatenate(arrays) if arrays else np.zeros((0, 3)),
            visible=np.concatenate(flags) if flags else np.zeros(0, dtype=bool),
            canonical_frame_id=canonical_frame_id,
            centres=None if centres is None else np.array(
                [centres.get(n, np.full(3, np.nan)) for n in names], dtype=np.float64).reshape(len(names), 3),
        )

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no RoI named {name!r} in this flow (has {list(self.names)})") from None

    def roi_points(self, name: str, visible_only: bool = False) -> np.ndarray:
        """(n, 3) points of one RoI; with ``visible_only`` just those tracked in this frame."""
        i = self.index(name)
        sl = slice(int(self._offsets[i]), int(self._offsets[i + 1]))
        pts = self.points[sl]
        return pts[self.visible[sl]] if visible_only else pts

    def centre(self, name: str) -> np.ndarray | None:
        """(3,) the RoI's carried centre (module doc); None when the flow carries none for it."""
        i = self.index(name)
        if self.centres is None or not np.isfinite(self.centres[i]).all():
            return None
        return self.centres[i].copy()

    def roi_visible(self, name: str) -> np.ndarray:
        i = self.index(name)
        return self.visible[int(self._offsets[i]) : int(self._offsets[i + 1])]

    def has(self, names: Sequence[str]) -> bool:
        return all(n in self.names for n in names)
