"""The surrogate objective J that scores a potential program on demonstrations (paper section V-C).

For one trajectory τ of length T with potentials φ(o_t), predicted stages μ̂_t and labelled stages
μ_t (t = 1..T):

- stage alignment ``C_stage = (1/T) Σ_{t=1}^{T} 1{μ̂_t = μ_t}``;
- progress monotonicity ``C_prog = Spearman(φ(o_t), t/T)`` — defined as 0.0 when T < 2 or φ is
  constant over τ (a flat potential carries no progress information, and 0.0 keeps J finite where
  the correlation is undefined);
- PBRS positivity ``C_pbrs = (1/(T−1)) Σ_{t=1}^{T−1} 1{γ φ(o_{t+1}) − φ(o_t) >= 0}`` — 0.0 when T < 2;

and over a set D of trajectories, exactly as the paper, a **sum**::

    J(φ, θ; D) = Σ_{τ in D} [λ1 C_stage + λ2 C_prog + λ3 C_pbrs]

:class:`SurrogateScore` also reports ``mean = J / |D|`` (and per-term means) so that scores on a
train and a validation split of different sizes can be compared. Spearman is
:func:`flora.eval.metrics.spearman`, the same one the evaluation metrics use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flora.eval.metrics import spearman

__all__ = [
    "SurrogateScore",
    "SurrogateWeights",
    "TrajectoryScore",
    "pbrs_positivity",
    "progress_monotonicity",
    "score_trajectory",
    "stage_alignment",
    "surrogate_objective",
]

ArrayLike1D = Sequence[float] | np.ndarray


def _potentials(values: ArrayLike1D) -> np.ndarray:
    """Potentials as a 1-D float64 array; ValueError if not 1-D or if any value is NaN/inf."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"potentials must be 1-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        idx = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"potentials must be finite, found {arr[idx]} at t={idx}")
    return arr


def _stages(name: str, values: ArrayLike1D) -> np.ndarray:
    """Stage indices as a 1-D numeric array; ValueError if not 1-D, not numeric or not finite."""
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name} must hold numeric stage indices, got dtype {arr.dtype}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _check_gamma(gamma: float) -> float:
    """γ as a float in [0, 1], else ValueError."""
    g = float(gamma)
    if not (math.isfinite(g) and 0.0 <= g <= 1.0):
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    return g


def stage_alignment(predicted_stages: ArrayLike1D, label_stages: ArrayLike1D) -> float:
    """C_stage = (1/T) Σ_t 1{μ̂_t = μ_t}; both sequences of length T >= 1 (ValueError otherwise)."""
    pred = _stages("predicted_stages", predicted_stages)
    lab = _stages("label_stages", label_stages)
    if pred.shape != lab.shape:
        raise ValueError(f"predicted_stages has {pred.size} steps but label_stages has {lab.size}")
    if pred.size == 0:
        raise ValueError("stage_alignment needs at least one step")
    return float(np.count_nonzero(pred == lab)) / pred.size


def progress_monotonicity(potentials: ArrayLike1D) -> float:
    """C_prog = Spearman(φ(o_t), t/T), t = 1..T; 0.0 when T < 2 or φ is constant."""
    phi = _potentials(potentials)
    t = phi.size
    return spearman(phi, np.arange(1, t + 1, dtype=np.float64) / max(t, 1))


def pbrs_positivity(potentials: ArrayLike1D, gamma: float) -> float:
    """C_pbrs = (1/(T−1)) Σ_{t=1}^{T−1} 1{γφ(o_{t+1}) − φ(o_t) >= 0}; 0.0 when T < 2."""
    phi = _potentials(potentials)
    g = _check_gamma(gamma)
    if phi.size < 2:
        return 0.0
    return float(np.count_nonzero(g * phi[1:] - phi[:-1] >= 0.0)) / (phi.size - 1)


@dataclass(frozen=True)
class SurrogateWeights:
    """Weights of the three terms of J; each finite and >= 0."""

    lambda_stage: float = 1.0
    """λ1, weight of stage alignment C_stage."""
    lambda_prog: float = 1.0
    """λ2, weight of progress monotonicity C_prog."""
    lambda_pbrs: float = 1.0
    """λ3, weight of PBRS positivity C_pbrs."""

    def __post_init__(self) -> None:
        for name in ("lambda_stage", "lambda_prog", "lambda_pbrs"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class TrajectoryScore:
    """The terms of J for one trajectory."""

    c_stage: float
    """Stage alignment C_stage in [0, 1]."""
    c_prog: float
    """Progress monotonicity C_prog in [-1, 1]."""
    c_pbrs: float
    """PBRS positivity C_pbrs in [0, 1]."""
    total: float
    """λ1 C_stage + λ2 C_prog + λ3 C_pbrs."""
    length: int
    """Number of steps T."""


@dataclass(frozen=True)
class SurrogateScore:
    """J over a set of trajectories, with per-trajectory detail."""

    total: float
    """J = Σ_τ [λ1 C_stage + λ2 C_prog + λ3 C_pbrs] (the paper's objective: a sum)."""
    mean: float
    """J / number of trajectories (to compare sets of different sizes, e.g. train vs validation)."""
    mean_stage: float
    """Mean C_stage over the trajectories (unweighted)."""
    mean_prog: float
    """Mean C_prog over the trajectories (unweighted)."""
    mean_pbrs: float
    """Mean C_pbrs over the trajectories (unweighted)."""
    per_trajectory: tuple[TrajectoryScore, ...]
    """One :class:`TrajectoryScore` per trajectory, in input order."""

    @property
    def num_trajectories(self) -> int:
        """Number of trajectories scored."""
        return len(self.per_trajectory)


def score_trajectory(
    potentials: ArrayLike1D,
    predicted_stages: ArrayLike1D,
    label_stages: ArrayLike1D,
    gamma: float,
    weights: SurrogateWeights | None = None,
) -> TrajectoryScore:
    """The three terms of J and their weighted sum for one trajectory of T >= 1 steps."""
    w = weights if weights is not None else SurrogateWeights()
    phi = _potentials(potentials)
    pred = _stages("predicted_stages", predicted_stages)
    if phi.shape != pred.shape:
        raise ValueError(f"potentials has {phi.size} steps but predicted_stages has {pred.size}")
    c_stage = stage_alignment(pred, label_stages)
    c_prog = progress_monotonicity(phi)
    c_pbrs = pbrs_positivity(phi, gamma)
    total = w.lambda_stage * c_stage + w.lambda_prog * c_prog + w.lambda_pbrs * c_pbrs
    return TrajectoryScore(c_stage=c_stage, c_prog=c_prog, c_pbrs=c_pbrs, total=total, length=phi.size)


def surrogate_objective(
    trajectories: Sequence[tuple[ArrayLike1D, ArrayLike1D, ArrayLike1D]],
    gamma: float,
    weights: SurrogateWeights | None = None,
) -> SurrogateScore:
    """J over ``trajectories``, each a ``(potentials, predicted_stages, label_stages)`` triple.

    ValueError on an empty set, a trajectory that is not a triple, mismatched lengths within a
    trajectory, an empty trajectory or NaN potentials (the message names the trajectory).
    """
    w = weights if weights is not None else SurrogateWeights()
    _check_gamma(gamma)
    items = list(trajectories)
    if not items:
        raise ValueError("surrogate_objective needs at least one trajectory")
    scores = []
    for i, item in enumerate(items):
        if len(item) != 3:
            raise ValueError(
                f"trajectory {i}: expected (potentials, predicted_stages, label_stages), got {len(item)} items"
            )
        try:
            scores.append(score_trajectory(item[0], item[1], item[2], gamma, w))
        except ValueError as err:
            raise ValueError(f"trajectory {i}: {err}") from err
    n = len(scores)
    total = math.fsum(s.total for s in scores)
    return SurrogateScore(
        total=total,
        mean=total / n,
        mean_stage=math.fsum(s.c_stage for s in scores) / n,
        mean_prog=math.fsum(s.c_prog for s in scores) / n,
        mean_pbrs=math.fsum(s.c_pbrs for s in scores) / n,
        per_trajectory=tuple(scores),
    )
