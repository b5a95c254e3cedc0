"""Flow primitives: the named quantities a potential program may compute from the motion flow.

This is the *whole* vocabulary a program has besides arithmetic and an allow-listed slice of numpy,
and the same list (rendered by :func:`describe_primitives`) is what the proposers — the built-in
symbolic one and the LLM — are given. Everything here is pure numpy, deterministic, and finite on
finite input.

Conventions shared by every flow primitive:

* Positions are metres in the canonical object-centric frame of the flow (``o.canonical_frame_id``),
  whose ``z`` axis points up (so ``height`` is ``z`` and "horizontal" is the ``x``–``y`` plane).
* ``roi`` is an RoI name from the task's RoI spec (``"gripper"``, ``"object"``, ``"target"``, ...).
  An unknown name raises ``KeyError``; an RoI with no points raises ``ValueError``.
* **Position.** A RoI's position (``centroid`` and everything built on it) is its carried centre
  when the flow has one (the generator's flows do): the middle of its visible keypoints' t = 0 extent,
  moved since by the motion its keypoints agree on. Otherwise:
* **Occlusion.** A RoI's position is computed from its *visible* keypoints. When none is visible in
  a frame, the primitives fall back to all of the RoI's keypoints, which hold the tracker's last
  estimate for occluded points (the flow always carries every keypoint, visible or not). Keypoints
  with non-finite coordinates are ignored. Hence a fully occluded RoI reads as "where it was last
  seen", not as a jump to the origin.
* Pairs of frames (``o_t``, ``o_0``) are the current frame and the episode's first frame; keypoint
  ``i`` of a RoI is the same physical point in both (that is what tracking provides).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from flora.flow.motion_flow import MotionFlow

__all__ = [
    "PRIMITIVES",
    "axis_offset",
    "centroid",
    "clip",
    "describe_primitives",
    "displacement",
    "displacement_norm",
    "distance",
    "height",
    "height_change",
    "horizontal_distance",
    "min_distance",
    "progress",
    "roi_points",
    "rotation_about_axis",
    "rotation_angle",
    "sigmoid",
    "smooth_max",
    "smooth_min",
    "spread",
    "stage_progress",
    "tolerance",
    "visible_fraction",
]

Axis = str | int
_AXES = {"x": 0, "y": 1, "z": 2}

# Pairwise distances are computed in blocks of at most this many pairs, so a large RoI pair never
# allocates an (n_a, n_b, 3) array at once.
_PAIR_BLOCK = 1 << 16


# ---------------------------------------------------------------------------------------------------
# internal helpers


def _axis_index(axis: Axis) -> int:
    if isinstance(axis, str) and axis.lower() in _AXES:
        return _AXES[axis.lower()]
    if isinstance(axis, int | np.integer) and not isinstance(axis, bool) and 0 <= int(axis) <= 2:
        return int(axis)
    raise ValueError(f"axis must be 'x', 'y', 'z' or 0..2, got {axis!r}")


def _unit_axis(axis: Axis) -> np.ndarray:
    e = np.zeros(3)
    e[_axis_index(axis)] = 1.0
    return e


def _check_flow(o: object, what: str = "o") -> MotionFlow:
    if not isinstance(o, MotionFlow):
        raise TypeError(f"{what} must be a MotionFlow (o_t or o_0), got {type(o).__name__}")
    return o


def _tracked_points(o: MotionFlow, roi: str) -> np.ndarray:
    """The points a RoI's position is computed from: visible finite ones, else all finite ones."""
    _check_flow(o)
    pts = o.roi_points(roi)
    if len(pts) == 0:
        raise ValueError(f"RoI {roi!r} has no keypoints")
    finite = np.isfinite(pts).all(axis=1)
    seen = finite & o.roi_visible(roi)
    if seen.any():
        return pts[seen]
    if finite.any():
        return pts[finite]
    raise ValueError(f"RoI {roi!r} has no keypoints with finite coordinates")


def _paired_points(o_t: MotionFlow, o_0: MotionFlow, roi: str) -> tuple[np.ndarray, np.ndarray]:
    """Corresponding keypoints of a RoI at t and 0: those visible and finite in both, else all finite."""
    _check_flow(o_t, "o_t")
    _check_flow(o_0, "o_0")
    p_t, p_0 = o_t.roi_points(roi), o_0.roi_points(roi)
    if len(p_t) != len(p_0):
        raise ValueError(f"RoI {roi!r} has {len(p_t)} keypoints at t but {len(p_0)} at 0; they must correspond")
    finite = np.isfinite(p_t).all(axis=1) & np.isfinite(p_0).all(axis=1)
    both = finite & o_t.roi_visible(roi) & o_0.roi_visible(roi)
    keep = both if both.sum() >= 3 else finite
    return p_t[keep], p_0[keep]


def _kabsch(p_0: np.ndarray, p_t: np.ndarray) -> np.ndarray:
    """Rotation R minimising Σ‖R (p_0 - c_0) - (p_t - c_t)‖² (Kabsch 1976); identity if under-determined."""
    if len(p_0) < 3:
        return np.eye(3)
    a = p_0 - p_0.mean(axis=0)
    b = p_t - p_t.mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    # The sign fix keeps R a proper rotation (det +1) instead of a reflection.
    d = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def _vee_skew(r: np.ndarray) -> np.ndarray:
    """vee(R - Rᵀ) = 2 sin(θ) k for a rotation by θ about unit axis k."""
    return np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])


def _median_rows(pts: np.ndarray) -> np.ndarray:
    """Per-column median of an (n, 3) array; equals ``np.median(pts, axis=0)`` at a fraction of its
    overhead for the small point sets of one RoI (this runs several times per frame)."""
    s = np.sort(pts, axis=0)
    n = len(s)
    return 0.5 * (s[(n - 1) // 2] + s[n // 2])


def _out(value: Any) -> Any:
    """Python float for a scalar result, the array otherwise (programs mostly do scalar arithmetic)."""
    arr = np.asarray(value, dtype=np.float64)
    return float(arr) if arr.ndim == 0 else arr


# ---------------------------------------------------------------------------------------------------
# flow primitives


def centroid(o: MotionFlow, roi: str) -> np.ndarray:
    """Position of a RoI, shape (3,), metres: its carried centre when the flow has one, else the
    per-axis median of its visible keypoints.

    The carried centre is the middle of the RoI's t = 0 extent moved by its own points' motion, so it
    does not shift when the camera comes to see other surfaces of the object (``MotionFlow``). The
    median (not the mean) keeps a few mistracked points from dragging the position. When no
    keypoint is visible it falls back to all keypoints (the tracker's last estimates), so an
    occluded RoI stays where it was last seen.
    """
    centre = _check_flow(o).centre(roi)
    return centre if centre is not None else _median_rows(_tracked_points(o, roi))


def roi_points(o: MotionFlow, roi: str) -> np.ndarray:
    """The RoI's keypoints used for its position, shape (n, 3), metres (a copy, safe to modify).

    Visible finite keypoints, or all finite ones when none is visible (the rule of ``centroid``'s median).
    For custom geometry beyond the other primitives; n >= 1.
    """
    return _tracked_points(o, roi).copy()


def distance(o: MotionFlow, roi_a: str, roi_b: str) -> float:
    """Euclidean distance between the centroids of two RoIs, metres (>= 0)."""
    return float(np.linalg.norm(centroid(o, roi_a) - centroid(o, roi_b)))


def horizontal_distance(o: MotionFlow, roi_a: str, roi_b: str) -> float:
    """Distance between two RoI centroids in the horizontal x–y plane (ignoring height), metres (>= 0)."""
    d = centroid(o, roi_a) - centroid(o, roi_b)
    return float(math.hypot(d[0], d[1]))


def min_distance(o: MotionFlow, roi_a: str, roi_b: str) -> float:
    """Smallest distance between any keypoint of ``roi_a`` and any of ``roi_b``, metres (>= 0).

    A contact/closeness cue that centroids miss for large RoIs (a gripper touching the edge of a
    drawer handle). Uses the same visible-else-all points as ``centroid``.
    """
    a, b = _tracked_points(o, roi_a), _tracked_points(o, roi_b)
    best = math.inf
    rows = max(1, _PAIR_BLOCK // len(b))
    for start in range(0, len(a), rows):
        block = a[start : start + rows]
        d2 = ((block[:, None, :] - b[None, :, :]) ** 2).sum(axis=-1)
        best = min(best, float(d2.min()))
    return math.sqrt(best)


def axis_offset(o: MotionFlow, roi_a: str, roi_b: str, axis: Axis) -> float:
    """Signed offset of ``roi_a``'s centroid from ``roi_b``'s along one canonical axis, metres.

    ``axis`` is ``"x"``, ``"y"``, ``"z"`` (or 0, 1, 2). Positive when ``roi_a`` lies on the +axis side
    of ``roi_b``: ``axis_offset(o, "gripper", "object", "z") > 0`` means the gripper is above.
    """
    i = _axis_index(axis)
    return float(centroid(o, roi_a)[i] - centroid(o, roi_b)[i])


def height(o: MotionFlow, roi: str) -> float:
    """Height of a RoI's centroid: its z coordinate in the canonical frame, metres."""
    return float(centroid(o, roi)[2])


def displacement(o_t: MotionFlow, o_0: MotionFlow, roi: str) -> np.ndarray:
    """How far a RoI's centroid moved since the first frame, centroid_t - centroid_0, shape (3,), metres."""
    return centroid(o_t, roi) - centroid(o_0, roi)


def displacement_norm(o_t: MotionFlow, o_0: MotionFlow, roi: str) -> float:
    """Length of ``displacement``: distance the RoI's centroid moved since the first frame, metres (>= 0)."""
    return float(np.linalg.norm(displacement(o_t, o_0, roi)))


def height_change(o_t: MotionFlow, o_0: MotionFlow, roi: str) -> float:
    """Signed change of a RoI's height since the first frame, metres (positive = lifted)."""
    return float(centroid(o_t, roi)[2] - centroid(o_0, roi)[2])


def rotation_angle(o_t: MotionFlow, o_0: MotionFlow, roi: str) -> float:
    """How far a RoI's keypoint set has rotated since the first frame, radians in [0, π].

    The best-fit rigid rotation between corresponding keypoints at 0 and t (Kabsch/SVD, translation
    removed), reported as its angle. Uses keypoints visible in both frames, or all finite ones when
    fewer than 3 are; with fewer than 3 points (or collinear ones, about their line) rotation is not
    observable and the result is 0 (or that of the best-fit rotation). For a lever, lid or door.
    """
    p_t, p_0 = _paired_points(o_t, o_0, roi)
    r = _kabsch(p_0, p_t)
    # atan2(|2 sin θ k|, 2 cos θ) is accurate near 0 and π, unlike arccos((tr R - 1) / 2).
    return float(math.atan2(np.linalg.norm(_vee_skew(r)), np.trace(r) - 1.0))


def rotation_about_axis(o_t: MotionFlow, o_0: MotionFlow, roi: str, axis: Axis) -> float:
    """Signed rotation of a RoI's keypoint set about one canonical axis since the first frame, radians.

    The twist of the Kabsch rotation (as in ``rotation_angle``) about ``axis`` (``"x"``, ``"y"``,
    ``"z"`` or 0..2): positive is counter-clockwise looking down the +axis (right-hand rule), in
    (-π, π]. For a rotation purely about that axis it equals the rotation angle with sign; rotation
    about perpendicular axes is ignored. Ill-defined only for half-turns about a perpendicular axis.
    For a knob (z), a door or lever hinge (whichever axis the hinge is on).
    """
    p_t, p_0 = _paired_points(o_t, o_0, roi)
    r = _kabsch(p_0, p_t)
    # Swing-twist in closed form: with q = (w, v) the quaternion of R, the twist about n is
    # 2·atan2(v·n, w) = 2·atan2(vee(R - Rᵀ)·n, 1 + tr R) because vee(R - Rᵀ) = 4 w v and 1 + tr R = 4 w².
    return float(2.0 * math.atan2(float(_vee_skew(r) @ _unit_axis(axis)), 1.0 + float(np.trace(r))))


def spread(o: MotionFlow, roi: str, quantile: float = 0.1) -> float:
    """Robust extent of a RoI's keypoint set along its main axis, metres (>= 0).

    The keypoints are projected on their first principal axis (found from the points within 3× the
    median distance of the median point) and the spread is the distance between the ``quantile`` and
    ``1 - quantile`` points of that projection, so a few outliers do not count.
    For a gripper whose keypoints sit on the two fingers this is a proxy of the opening: it grows as
    the fingers part and shrinks as they close on an object. 0 with fewer than 2 points.
    """
    q = float(quantile)
    if not 0.0 <= q < 0.5:
        raise ValueError(f"quantile must be in [0, 0.5), got {quantile!r}")
    pts = _tracked_points(o, roi)
    # The principal axis comes from the points near the median only: one far outlier would otherwise
    # turn the axis towards itself and the spread along the real main axis would be lost.
    radius = np.linalg.norm(pts - _median_rows(pts), axis=1)
    pts = pts[radius <= 3.0 * np.median(radius) + 1e-12]
    if len(pts) < 2:
        return 0.0
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    proj = centred @ vt[0]
    lo, hi = np.quantile(proj, [q, 1.0 - q])
    return float(hi - lo)


def visible_fraction(o: MotionFlow, roi: str) -> float:
    """Fraction of a RoI's keypoints visible (tracked) in this frame, in [0, 1]; 0 for an empty RoI.

    Low values flag occlusion (e.g. an object inside the gripper or a drawer), which a program can use
    to trust position-based terms less.
    """
    _check_flow(o)
    vis = o.roi_visible(roi)
    return float(vis.mean()) if len(vis) else 0.0


# ---------------------------------------------------------------------------------------------------
# scalar helpers (accept numbers or numpy arrays; return a float for a number)


def clip(x: float, low: float, high: float) -> float:
    """``x`` limited to ``[low, high]`` (``low <= high``)."""
    if low > high:
        raise ValueError(f"clip: low {low} > high {high}")
    return _out(np.clip(x, low, high))


def sigmoid(x: float, center: float = 0.0, scale: float = 1.0) -> float:
    """Logistic function 1 / (1 + exp(-(x - center) / scale)), in (0, 1).

    A soft threshold: 0.5 at ``center``; ``scale`` (same unit as ``x``) sets the width, and a negative
    scale flips it, e.g. ``sigmoid(d, 0.02, -0.005)`` is ~1 when a distance ``d`` is well below 2 cm.
    """
    if scale == 0:
        raise ValueError("sigmoid: scale must be non-zero")
    z = (np.asarray(x, dtype=np.float64) - center) / scale
    # Split by sign so exp never overflows: 1/(1+e^-z) for z >= 0, e^z/(1+e^z) for z < 0.
    ez = np.exp(-np.abs(z))
    return _out(np.where(z >= 0, 1.0 / (1.0 + ez), ez / (1.0 + ez)))


def tolerance(
    x: float,
    lower: float,
    upper: float,
    margin: float = 0.0,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
) -> float:
    """Bounded reward in [0, 1]: 1 when ``lower <= x <= upper``, decaying outside (dm_control style).

    Outside the bounds the value falls with the distance ``d`` to the nearest bound: ``margin`` (same
    unit as ``x``) is the distance at which it equals ``value_at_margin``. ``sigmoid`` is
    ``"gaussian"`` (smooth, never exactly 0) or ``"linear"`` (reaches 0 at
    ``margin / (1 - value_at_margin)``). With ``margin = 0`` it is a hard 0/1 indicator. Use
    ``-inf``/``inf`` bounds (``np.inf``) for one-sided terms, e.g. ``tolerance(dist, 0, 0.01, 0.1)``.
    """
    if lower > upper:
        raise ValueError(f"tolerance: lower {lower} > upper {upper}")
    if margin < 0:
        raise ValueError(f"tolerance: margin must be >= 0, got {margin}")
    if not 0.0 < value_at_margin < 1.0:
        raise ValueError(f"tolerance: value_at_margin must be in (0, 1), got {value_at_margin}")
    xa = np.asarray(x, dtype=np.float64)
    inside = (lower <= xa) & (xa <= upper)
    if margin == 0:
        return _out(np.where(inside, 1.0, 0.0))
    d = np.where(xa < lower, lower - xa, xa - upper) / margin
    if sigmoid == "gaussian":
        scale = math.sqrt(-2.0 * math.log(value_at_margin))
        outside = np.exp(-0.5 * (d * scale) ** 2)
    elif sigmoid == "linear":
        scaled = d * (1.0 - value_at_margin)
        outside = np.where(np.abs(scaled) < 1.0, 1.0 - scaled, 0.0)
    else:
        raise ValueError(f"tolerance: sigmoid must be 'gaussian' or 'linear', got {sigmoid!r}")
    return _out(np.where(inside, 1.0, outside))


def progress(x: float, start: float, goal: float) -> float:
    """How far ``x`` has gone from ``start`` towards ``goal``, clipped to [0, 1].

    ``(x - start) / (goal - start)``; works in either direction (``goal < start`` for a distance that
    should shrink). When ``start == goal`` the progress is 1 (nothing left to do).
    """
    if goal == start:
        return _out(np.ones_like(np.asarray(x, dtype=np.float64)))
    return _out(np.clip((np.asarray(x, dtype=np.float64) - start) / (goal - start), 0.0, 1.0))


def _boltzmann(values: Sequence[float], temperature: float, sign: float) -> float:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError("smooth_min/smooth_max: need at least one value")
    if temperature < 0:
        raise ValueError(f"smooth_min/smooth_max: temperature must be >= 0, got {temperature}")
    extreme = float(v.max() if sign > 0 else v.min())
    if temperature == 0 or not np.isfinite(v).all():
        return extreme
    # Shift by the extreme so every exponent is <= 0 (no overflow); weights favour the extreme value.
    w = np.exp(sign * (v - extreme) / temperature)
    return float((w * v).sum() / w.sum())


def smooth_min(values: Sequence[float], temperature: float = 0.05) -> float:
    """Soft minimum of a list of numbers: their Boltzmann-weighted mean, favouring the smallest.

    The result always lies between min(values) and max(values) — so combining terms in [0, 1] stays in
    [0, 1] — and tends to the hard minimum as ``temperature`` (same unit as the values) goes to 0;
    ``temperature = 0`` is the hard minimum. A differentiable "all of these must hold".
    """
    return _boltzmann(values, temperature, -1.0)


def smooth_max(values: Sequence[float], temperature: float = 0.05) -> float:
    """Soft maximum of a list of numbers: their Boltzmann-weighted mean, favouring the largest.

    Between min(values) and max(values), tending to the hard maximum as ``temperature`` goes to 0
    (``temperature = 0`` is the hard maximum). A differentiable "any of these".
    """
    return _boltzmann(values, temperature, 1.0)


def stage_progress(stage: int, num_stages: int, within: float) -> float:
    """Potential of a staged task: (stage + clip(within, 0, 1)) / num_stages, clipped to [0, 1].

    ``stage`` is the index of the current subtask (0-based), ``within`` the progress inside it. This
    makes the potential rise monotonically across stages: every point of stage k+1 is above every
    point of stage k. ``num_stages >= 1``.
    """
    if num_stages < 1:
        raise ValueError(f"stage_progress: num_stages must be >= 1, got {num_stages}")
    value = (float(stage) + min(max(float(within), 0.0), 1.0)) / float(num_stages)
    return min(max(value, 0.0), 1.0)


PRIMITIVES: dict[str, Callable[..., Any]] = {
    f.__name__: f
    for f in (
        centroid,
        roi_points,
        distance,
        horizontal_distance,
        min_distance,
        axis_offset,
        height,
        displacement,
        displacement_norm,
        height_change,
        rotation_angle,
        rotation_about_axis,
        spread,
        visible_fraction,
        clip,
        sigmoid,
        tolerance,
        progress,
        smooth_min,
        smooth_max,
        stage_progress,
    )
}
"""Every primitive a program may call, by the name it calls it with."""


def _signature(fn: Callable[..., Any]) -> str:
    # Annotations are strings here (postponed evaluation), so they render without quotes.
    parts = []
    for p in inspect.signature(fn).parameters.values():
        text = p.name if p.annotation is inspect.Parameter.empty else f"{p.name}: {p.annotation}"
        if p.default is not inspect.Parameter.empty:
            text += f" = {p.default!r}"
        parts.append(text)
    ret = inspect.signature(fn).return_annotation
    arrow = "" if ret is inspect.Signature.empty else f" -> {ret}"
    return f"{fn.__name__}({', '.join(parts)}){arrow}"


def describe_primitives() -> str:
    """The primitives as prompt text: the shared conventions, then each signature with its docstring."""
    conventions = inspect.cleandoc(__doc__ or "").split("Conventions shared by every flow primitive:", 1)[-1].strip()
    lines = ["Flow primitives (call them by name; `o`, `o_t`, `o_0` are motion flows).", "", conventions, ""]
    for fn in PRIMITIVES.values():
        lines.append(_signature(fn))
        doc = inspect.getdoc(fn) or ""
        lines.extend("    " + line if line else "" for line in doc.splitlines())
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
