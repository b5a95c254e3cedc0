"""Reward-quality metrics (paper section VI-A) and the one Spearman rank correlation of the project.

Definitions (ρ is Spearman's rank correlation, :func:`spearman`):

- **process alignment** of one trajectory: ρ(r_t, t) between its per-step reward (or potential)
  values and time, :func:`process_alignment`;
- **reward rank** of a set of trajectories: ρ between the per-trajectory scores a reward model gives
  and reference returns (the paper: Meta-World's dense-reward returns), :func:`reward_rank`;
- **reward difference**: scores min-max normalised over the whole set to [0, 1], then the mean over
  successful trajectories minus the mean over failed ones, :func:`reward_difference`;
- **value-order correlation** (VOC, Ma et al. 2024, "Vision language models are in-context value
  learners"): ρ between the values predicted for (possibly shuffled) frames and the frames' true
  chronological indices, :func:`value_order_correlation`.

Conventions: ρ is defined as 0.0, never NaN, when fewer than two values are given or when either
input is constant (no ranking information: "no correlation"); all-equal scores give a reward
difference of 0.0. NaN or ±inf inputs raise ValueError. ``flora.learning.surrogate`` uses the same
:func:`spearman` for C_prog, so train-time and evaluation numbers can be compared directly.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "average_ranks",
    "process_alignment",
    "reward_difference",
    "reward_rank",
    "spearman",
    "value_order_correlation",
]

ArrayLike1D = Sequence[float] | np.ndarray


def _as_1d_finite(name: str, values: ArrayLike1D) -> np.ndarray:
    """``values`` as a 1-D float64 array; ValueError naming ``name`` if it is not 1-D or not finite."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = arr[~np.isfinite(arr)][0]
        raise ValueError(f"{name} must be finite, found {bad} at index {int(np.flatnonzero(~np.isfinite(arr))[0])}")
    return arr


def average_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n of a 1-D array; tied values share the mean of their ranks (rankdata's 'average')."""
    n = values.size
    order = np.argsort(values, kind="stable")
    sorted_vals = values[order]
    # A tie group starts wherever the sorted value changes; its members get the mean of the
    # 1-based positions start+1 .. end, i.e. (start + end + 1) / 2.
    starts = np.flatnonzero(np.concatenate(([True], sorted_vals[1:] != sorted_vals[:-1])))
    ends = np.append(starts[1:], n)
    ranks = np.empty(n, dtype=np.float64)
    ranks[order] = np.repeat((starts + ends + 1) / 2.0, ends - starts)
    return ranks


def spearman(x: ArrayLike1D, y: ArrayLike1D) -> float:
    """Spearman's ρ: the Pearson correlation of the average ranks of ``x`` and ``y``.

    Equal lengths required (ValueError otherwise). Returns 0.0 when n < 2 or either input is
    constant. Matches ``scipy.stats.spearmanr`` elsewhere, at a fraction of its cost (it runs in the
    BO inner loop).
    """
    xa = _as_1d_finite("x", x)
    ya = _as_1d_finite("y", y)
    if xa.shape != ya.shape:
        raise ValueError(f"spearman needs equal lengths, got {xa.size} and {ya.size}")
    n = xa.size
    # Constancy is tested on the raw values: exact, unlike a near-zero rank variance.
    if n < 2 or np.all(xa == xa[0]) or np.all(ya == ya[0]):
        return 0.0
    # Average ranks always sum to n(n+1)/2, so their mean is exactly (n+1)/2.
    mean = (n + 1) / 2.0
    rx = average_ranks(xa) - mean
    ry = average_ranks(ya) - mean
    rho = float(np.dot(rx, ry) / np.sqrt(np.dot(rx, rx) * np.dot(ry, ry)))
    return min(1.0, max(-1.0, rho))


def process_alignment(values: ArrayLike1D) -> float:
    """ρ(values_t, t) for the per-step reward or potential values of ONE trajectory, t = 0..T-1."""
    arr = _as_1d_finite("values", values)
    return spearman(arr, np.arange(arr.size, dtype=np.float64))


def reward_rank(scores: ArrayLike1D, reference_returns: ArrayLike1D) -> float:
    """ρ between per-trajectory scores from a reward model and the trajectories' reference returns."""
    s = _as_1d_finite("scores", scores)
    r = _as_1d_finite("reference_returns", reference_returns)
    if s.shape != r.shape:
        raise ValueError(f"scores has {s.size} values but reference_returns has {r.size}")
    return spearman(s, r)


def reward_difference(scores: ArrayLike1D, success: Sequence[bool] | np.ndarray) -> float:
    """Mean normalised score of successful trajectories minus that of failed ones.

    Scores are min-max normalised over the whole set, ``(s - min) / (max - min)`` in [0, 1], so the
    result is in [-1, 1]. All-equal scores give 0.0. ``success`` holds one bool (or 0/1) per
    trajectory; ValueError when either class is empty.
    """
    s = _as_1d_finite("scores", scores)
    flags = np.asarray(success)
    if flags.shape != s.shape:
        raise ValueError(f"scores has shape {s.shape} but success has shape {flags.shape}")
    if flags.dtype != np.bool_:
        if not np.all((flags == 0) | (flags == 1)):
            raise ValueError("success must hold booleans (or 0/1)")
        flags = flags.astype(bool)
    n_success = int(flags.sum())
    if n_success == 0 or n_success == flags.size:
        raise ValueError(
            f"reward_difference needs both classes: {n_success} successful and "
            f"{flags.size - n_success} failed trajectories"
        )
    lo, hi = float(s.min()), float(s.max())
    if hi == lo:
        return 0.0
    norm = (s - lo) / (hi - lo)
    return float(norm[flags].mean() - norm[~flags].mean())


def value_order_correlation(values: ArrayLike1D, order: ArrayLike1D | None = None) -> float:
    """VOC: ρ between predicted frame values and the frames' true chronological indices.

    ``order[i]`` is the true time index of the frame whose value is ``values[i]`` (frames are
    shuffled before a VLM sees them); default ``0..T-1`` (frames in order).
    """
    v = _as_1d_finite("values", values)
    if order is None:
        return spearman(v, np.arange(v.size, dtype=np.float64))
    o = _as_1d_finite("order", order)
    if o.shape != v.shape:
        raise ValueError(f"values has {v.size} entries but order has {o.size}")
    return spearman(v, o)
