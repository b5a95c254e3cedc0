"""The BO inner loop: finds the optimum of known functions, starts at the warm start, survives failures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flora.learning.bo import BOConfig, maximize_ucb

FAST = {"num_restarts": 2, "raw_samples": 32}  # the acquisition optimiser's effort; the GP-UCB loop is the same


def test_finds_the_maximum_of_a_quadratic_in_the_box() -> None:
    optimum = np.array([0.3, -1.2, 4.0])
    low, high = np.array([0.0, -2.0, 2.0]), np.array([1.0, 0.0, 6.0])
    result = maximize_ucb(lambda x: -float(np.sum(((x - optimum) / (high - low)) ** 2)), low, high,
                          x0=np.array([0.9, -0.1, 5.5]), config=BOConfig(budget=18, seed=1, **FAST))
    assert result.evaluations == 18
    np.testing.assert_allclose(result.xs[0], [0.9, -0.1, 5.5])  # the warm start comes first
    assert result.best_value > -0.01
    assert np.all(result.best_x >= low) and np.all(result.best_x <= high)
    assert result.best_value == max(result.values)


def test_beats_the_warm_start_and_is_deterministic_per_seed() -> None:
    def bumpy(x: np.ndarray) -> float:
        return float(np.sin(3 * x[0]) * np.cos(2 * x[1]) - 0.1 * np.sum(x**2))

    runs = [maximize_ucb(bumpy, np.array([-2.0, -2.0]), np.array([2.0, 2.0]), np.array([1.5, 1.5]),
                         BOConfig(budget=10, seed=7, **FAST)) for _ in range(2)]
    assert runs[0].best_value > bumpy(np.array([1.5, 1.5]))
    np.testing.assert_allclose(np.array(runs[0].xs), np.array(runs[1].xs))


def test_failed_evaluations_are_recorded_not_fatal() -> None:
    def fragile(x: np.ndarray) -> float:
        if x[0] > 0.7:
            raise RuntimeError("program raised")
        if x[0] < 0.1:
            return math.nan
        return -abs(x[0] - 0.5)

    result = maximize_ucb(fragile, np.zeros(1), np.ones(1), np.array([0.9]), BOConfig(budget=10, seed=0, **FAST))
    assert result.failures and "program raised" in result.failures[0]
    assert math.isnan(result.values[0])
    assert abs(result.best_x[0] - 0.5) < 0.1


@pytest.mark.parametrize("kwargs", [{"budget": 1}, {"budget": 3, "initial_points": 1}])
def test_tiny_budgets_start_at_the_warm_start(kwargs: dict) -> None:
    result = maximize_ucb(lambda x: -float(x[0] ** 2), np.array([-1.0]), np.array([1.0]), np.array([0.5]),
                          BOConfig(**kwargs))
    assert result.evaluations == kwargs["budget"] and result.xs[0][0] == 0.5


def test_no_parameters_means_one_evaluation() -> None:
    result = maximize_ucb(lambda x: 1.5, np.zeros(0), np.zeros(0), np.zeros(0), BOConfig(budget=10))
    assert result.evaluations == 1 and result.best_value == 1.5


@pytest.mark.parametrize("kwargs", [{"budget": 0}, {"beta": -1.0}, {"beta": math.inf}, {"threads": 0}])
def test_bad_config(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        BOConfig(**kwargs)


def test_bad_bounds() -> None:
    with pytest.raises(ValueError, match="bad bounds"):
        maximize_ucb(lambda x: 0.0, np.ones(2), np.zeros(2))


def test_the_warm_start_is_evaluated_bit_exactly() -> None:
    # A value whose round trip through the unit cube of these bounds is not exact in floating point.
    low, high, x0 = np.array([0.0]), np.array([0.3]), np.array([0.092])
    assert low + (x0 - low) / (high - low) * (high - low) != x0
    seen: list[float] = []
    result = maximize_ucb(lambda x: seen.append(float(x[0])) or 0.0, low, high, x0, BOConfig(budget=1))
    assert seen == [0.092] and result.best_x[0] == 0.092


def test_a_warm_start_outside_the_box_is_clipped_into_it() -> None:
    result = maximize_ucb(lambda x: -float(x[0]), np.array([0.0]), np.array([1.0]), np.array([3.0]),
                          BOConfig(budget=1))
    assert result.xs[0][0] == 1.0


def test_the_search_runs_on_its_own_thread_count_and_gives_the_callers_back() -> None:
    import torch

    seen: list[int] = []
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        def watched(x: np.ndarray) -> float:
            seen.append(torch.get_num_threads())
            if x[0] < -0.8:
                raise RuntimeError("program raised")  # a failing evaluation must not leak the setting either
            return -float(x[0] ** 2)

        runs = [maximize_ucb(watched, np.array([-1.0]), np.array([1.0]), np.array([0.5]),
                             BOConfig(budget=5, seed=3, threads=t, **FAST)) for t in (1, 2)]
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert set(seen[:5]) == {1} and set(seen[5:]) == {2}
    assert all(r.failures and r.evaluations == 5 for r in runs)
