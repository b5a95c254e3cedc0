"""Builders for objects many tests need: motion flows, edited copies of them, synthetic demos.

Import as ``from tests.builders import ...``. Everything is deterministic: the same arguments give the
same arrays, so tests never depend on a global random state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from flora.flow import MotionFlow

__all__ = [
    "cluster",
    "make_flow",
    "moved",
    "occluded",
    "pick_and_lift",
    "rotated",
    "rotation_matrix",
    "with_points",
]


def cluster(center: ArrayLike, n: int = 8, radius: float = 0.01, seed: int = 0) -> np.ndarray:
    """``n`` points scattered around ``center`` (metres), shape (n, 3); not collinear for n >= 3."""
    rng = np.random.default_rng(seed)
    return np.asarray(center, dtype=np.float64).reshape(1, 3) + radius * rng.standard_normal((n, 3))


def make_flow(
    rois: Mapping[str, ArrayLike],
    visible: Mapping[str, ArrayLike | bool] | None = None,
    frame: str = "object",
) -> MotionFlow:
    """A flow from ``{roi: points}``; a value of shape (3,) means ``cluster(value)`` (8 points).

    ``visible`` maps a RoI to a per-point mask or one bool for all its points; RoIs it leaves out
    are fully visible.
    """
    groups: dict[str, np.ndarray] = {}
    for i, (name, value) in enumerate(rois.items()):
        arr = np.asarray(value, dtype=np.float64)
        groups[name] = cluster(arr, seed=i) if arr.shape == (3,) else arr.reshape(-1, 3)
    flags = {}
    for name, pts in groups.items():
        v = True if visible is None or name not in visible else visible[name]
        flags[name] = np.broadcast_to(np.asarray(v, dtype=bool), (len(pts),)).copy()
    return MotionFlow.from_groups(groups, visible=flags, canonical_frame_id=frame)


def _slice(flow: MotionFlow, roi: str) -> slice:
    i = flow.index(roi)
    start = int(flow.counts[:i].sum())
    return slice(start, start + int(flow.counts[i]))


def with_points(
    flow: MotionFlow, roi: str, points: ArrayLike | None = None, visible: ArrayLike | bool | None = None
) -> MotionFlow:
    """A copy of ``flow`` with one RoI's points and/or visibility replaced (same point count)."""
    sl = _slice(flow, roi)
    pts = flow.points.copy()
    vis = flow.visible.copy()
    if points is not None:
        pts[sl] = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if visible is not None:
        vis[sl] = np.broadcast_to(np.asarray(visible, dtype=bool), (sl.stop - sl.start,))
    return MotionFlow(flow.names, flow.counts, pts, vis, flow.canonical_frame_id)


def moved(flow: MotionFlow, roi: str, offset: ArrayLike) -> MotionFlow:
    """A copy with every point of ``roi`` translated by ``offset`` (metres)."""
    return with_points(flow, roi, flow.roi_points(roi) + np.asarray(offset, dtype=np.float64))


def rotation_matrix(axis: str | Sequence[float], angle: float) -> np.ndarray:
    """Right-handed rotation by ``angle`` radians about ``"x"``/``"y"``/``"z"`` or a 3-vector (Rodrigues)."""
    k = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}[axis] if isinstance(axis, str) else axis
    k = np.asarray(k, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * kx @ kx


def rotated(
    flow: MotionFlow, roi: str, angle: float, axis: str | Sequence[float] = "z", center: ArrayLike | None = None
) -> MotionFlow:
    """A copy with ``roi`` rotated by ``angle`` radians about ``axis`` through ``center`` (default: its mean)."""
    pts = flow.roi_points(roi)
    c = pts.mean(axis=0) if center is None else np.asarray(center, dtype=np.float64)
    return with_points(flow, roi, (pts - c) @ rotation_matrix(axis, angle).T + c)


def occluded(flow: MotionFlow, roi: str, mask: ArrayLike | bool = True) -> MotionFlow:
    """A copy with the points of ``roi`` selected by ``mask`` (default: all) marked not visible.

    Their coordinates are kept, as a tracker keeps its last estimate for a point it lost.
    """
    hidden = np.broadcast_to(np.asarray(mask, dtype=bool), (int(flow.counts[flow.index(roi)]),))
    return with_points(flow, roi, visible=flow.roi_visible(roi) & ~hidden)


def pick_and_lift(steps: int = 20, lift: float = 0.2, start_height: float = 0.3) -> list[MotionFlow]:
    """A synthetic pick-and-lift demo in the object frame: RoIs ``gripper``, ``object``, ``target``.

    For the first half the gripper descends from ``start_height`` above the object onto it; for the
    second half gripper and object rise together by ``lift`` metres towards the target above. So the
    gripper–object distance falls to ~0 and then stays there while the object's height rises.
    """
    gripper, obj = cluster((0.0, 0.0, 0.0), seed=1), cluster((0.0, 0.0, 0.0), seed=2)
    target = cluster((0.0, 0.0, lift), seed=3)
    half = max(steps // 2, 1)
    flows = []
    for t in range(steps):
        reach = min(t / half, 1.0)
        rise = max(t - half, 0) / max(steps - 1 - half, 1) * lift
        g = gripper + np.array([0.0, 0.0, (1.0 - reach) * start_height + rise])
        flows.append(make_flow({"gripper": g, "object": obj + np.array([0.0, 0.0, rise]), "target": target}))
    return flows
