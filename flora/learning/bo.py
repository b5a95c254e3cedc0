"""The numerical inner loop: Bayesian optimisation of θ with an Upper Confidence Bound acquisition.

Paper V-D: for a candidate program φ_k, ``θ*_k = argmax_θ J(θ; φ_k, D_train)`` by BO with UCB,
warm-started at the proposer's initial θ. Here: θ is scaled to the unit cube of its declared
bounds; the first points are the warm start plus a scrambled Sobol design; then a BoTorch
``SingleTaskGP`` (standardised outcomes) is refit after every evaluation and the next θ
maximises ``UCB(x) = μ(x) + sqrt(β)·σ(x)``.

An evaluation that fails (the program raises, times out or returns NaN) is recorded, not fatal:
it gets the worst value seen so far minus one standard deviation, so the GP learns to avoid it.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class BOConfig:
    """Budget and acquisition settings of the inner loop."""

    budget: int = 24
    """Objective evaluations in total, the warm start and the initial design included."""
    initial_points: int = 4
    """Points before the first GP fit: the warm start plus Sobol points."""
    beta: float = 2.0
    """UCB exploration weight β in μ + sqrt(β)·σ."""
    num_restarts: int = 4
    """Gradient restarts of the acquisition optimiser."""
    raw_samples: int = 128
    """Random candidates the restarts are chosen from."""
    seed: int = 0
    threads: int = 1
    """torch threads while BO runs. A GP on a few dozen points is all per-call overhead: one
    thread ran a 16-evaluation, 6-dimensional search 1.7x faster than torch's default two here,
    with another process busy (``bench/bo_speed.py``), and gives the same θ."""

    def __post_init__(self) -> None:
        if self.budget < 1 or self.initial_points < 1 or self.threads < 1:
            raise ValueError("budget, initial_points and threads must be at least 1")
        if not (math.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"beta must be a finite number >= 0, got {self.beta}")


@dataclass
class BOResult:
    best_x: np.ndarray
    best_value: float
    xs: list[np.ndarray] = field(default_factory=list)
    values: list[float] = field(default_factory=list)  # NaN where the evaluation failed
    failures: list[str] = field(default_factory=list)

    @property
    def evaluations(self) -> int:
        return len(self.xs)


def maximize_ucb(
    objective: Callable[[np.ndarray], float],
    low: np.ndarray,
    high: np.ndarray,
    x0: np.ndarray | None = None,
    config: BOConfig | None = None,
) -> BOResult:
    """Maximise ``objective`` over the box [low, high] with GP-UCB; returns every evaluation."""
    import torch

    config = config or BOConfig()
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        return _maximize_ucb(objective, low, high, x0, config)
    finally:
        torch.set_num_threads(previous_threads)


def _maximize_ucb(
    objective: Callable[[np.ndarray], float], low: np.ndarray, high: np.ndarray, x0: np.ndarray | None,
    config: BOConfig,
) -> BOResult:
    import torch
    from botorch.acquisition import UpperConfidenceBound
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from botorch.models.transforms.outcome import Standardize
    from botorch.optim import optimize_acqf
    from botorch.utils.sampling import manual_seed
    from gpytorch.mlls import ExactMarginalLogLikelihood

    low, high = np.asarray(low, dtype=float).reshape(-1), np.asarray(high, dtype=float).reshape(-1)
    if low.shape != high.shape or np.any(high < low):
        raise ValueError(f"bad bounds: low {low}, high {high}")
    dim = low.size
    span = np.where(high > low, high - low, 1.0)
    result = BOResult(best_x=np.asarray(x0 if x0 is not None else (low + high) / 2, dtype=float), best_value=-np.inf)

    def evaluate(unit: np.ndarray) -> None:
        evaluate_at(low + np.clip(unit, 0.0, 1.0) * (high - low))

    def evaluate_at(x: np.ndarray) -> None:
        try:
            value = float(objective(x))
            if not math.isfinite(value):
                raise ValueError(f"objective returned {value}")
        except Exception as exc:  # a failing program is data for the search, not a crash
            result.failures.append(f"θ={np.round(x, 4).tolist()}: {exc}")
            value = math.nan
        result.xs.append(x)
        result.values.append(value)
        if math.isfinite(value) and value > result.best_value:
            result.best_value, result.best_x = value, x

    # The warm start is evaluated exactly where it is (clipped into the box), not after a round trip
    # through the unit cube: that can move it by a rounding error, enough to break a tie in C_prog's
    # ranks, and θ* must never be worse than the proposer's θ.
    evaluate_at(np.clip(result.best_x, low, high))
    if dim == 0:
        return result
    generator = torch.Generator().manual_seed(config.seed)
    design = max(0, min(config.initial_points, config.budget) - 1)
    if design:  # SobolEngine.draw(0) raises: budget 1 means "evaluate the warm start only"
        sobol = torch.quasirandom.SobolEngine(dim, scramble=True, seed=config.seed)
        for unit in sobol.draw(design).double().numpy():
            evaluate(unit)
    bounds = torch.stack([torch.zeros(dim), torch.ones(dim)]).double()
    while result.evaluations < config.budget:
        train_x = torch.tensor(np.array([(x - low) / span for x in result.xs]), dtype=torch.double)
        y = np.array(result.values)
        ok = np.isfinite(y)
        if not ok.any():  # nothing to model yet: keep exploring
            evaluate(torch.rand(dim, generator=generator, dtype=torch.double).numpy())
            continue
        penalty = float(y[ok].min() - (y[ok].std() if ok.sum() > 1 else 1.0))
        train_y = torch.tensor(np.where(ok, y, penalty), dtype=torch.double).unsqueeze(-1)
        model = SingleTaskGP(train_x, train_y, outcome_transform=Standardize(m=1))
        # Seeded per evaluation (without touching the caller's global RNG): same seed, same search.
        with warnings.catch_warnings(), manual_seed(config.seed * 100_003 + result.evaluations):
            warnings.simplefilter("ignore")  # small-data GP fits warn about conditioning; the fit still stands
            # A failed hyper-parameter fit keeps the prior's values; BO goes on with them.
            with contextlib.suppress(Exception):
                fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
            acquisition = UpperConfidenceBound(model, beta=config.beta)
            candidate, _ = optimize_acqf(acquisition, bounds=bounds, q=1, num_restarts=config.num_restarts,
                                         raw_samples=config.raw_samples)
        evaluate(candidate.detach().numpy().reshape(-1))
    return result
