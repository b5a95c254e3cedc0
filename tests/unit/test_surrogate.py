"""Surrogate objective J (flora.learning.surrogate): each term by hand, against scipy, and J itself."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from flora.learning.surrogate import (
    SurrogateScore,
    SurrogateWeights,
    TrajectoryScore,
    pbrs_positivity,
    progress_monotonicity,
    score_trajectory,
    stage_alignment,
    surrogate_objective,
)

SETTINGS = settings(max_examples=60, deadline=None)

potential_lists = st.integers(0, 40).flatmap(
    lambda n: st.lists(st.one_of(st.integers(0, 4).map(float), st.floats(-10, 10)), min_size=n, max_size=n)
)


@st.composite
def trajectories(draw, min_len: int = 1, max_len: int = 30):
    """(potentials, predicted_stages, label_stages) of one random trajectory."""
    t = draw(st.integers(min_len, max_len))
    phi = draw(st.lists(st.floats(0.0, 1.0), min_size=t, max_size=t))
    pred = draw(st.lists(st.integers(0, 3), min_size=t, max_size=t))
    lab = draw(st.lists(st.integers(0, 3), min_size=t, max_size=t))
    return phi, pred, lab


# -- C_stage -----------------------------------------------------------------------------------------
def test_stage_alignment_hand_computed():
    assert stage_alignment([0, 0, 1, 1, 2], [0, 1, 1, 1, 2]) == pytest.approx(4 / 5)
    assert stage_alignment([2, 2], [2, 2]) == 1.0
    assert stage_alignment([0, 1, 2], [1, 2, 0]) == 0.0
    assert stage_alignment(np.array([1.0, 2.0]), np.array([1, 3])) == 0.5  # float stage indices compare by value


@SETTINGS
@given(trajectories())
def test_stage_alignment_is_fraction_of_matches(tr):
    _, pred, lab = tr
    assert stage_alignment(pred, lab) == sum(p == q for p, q in zip(pred, lab, strict=True)) / len(pred)


def test_stage_alignment_errors():
    with pytest.raises(ValueError, match="label_stages"):
        stage_alignment([0, 1], [0])
    with pytest.raises(ValueError, match="at least one"):
        stage_alignment([], [])
    with pytest.raises(ValueError, match="numeric"):
        stage_alignment(["reach", "grasp"], ["reach", "lift"])
    with pytest.raises(ValueError, match="finite"):
        stage_alignment([0.0, math.nan], [0, 1])


# -- C_prog ------------------------------------------------------------------------------------------
def test_progress_monotonicity_hand_computed():
    # ranks (1, 2, 4, 3) against time (1, 2, 3, 4): ρ = 1 − 6·2/(4·15) = 0.8
    assert progress_monotonicity([0.0, 1.0, 3.0, 2.0]) == pytest.approx(0.8)
    assert progress_monotonicity([0.0, 0.1, 0.5, 1.0]) == 1.0
    assert progress_monotonicity([1.0, 0.0]) == -1.0
    # ties: ranks (1.5, 1.5, 3) vs (1, 2, 3): centred (-.5, -.5, 1)·(-1, 0, 1) = 1.5 over √(1.5·2) → √3/2
    assert progress_monotonicity([0.2, 0.2, 0.9]) == pytest.approx(math.sqrt(3) / 2)


def test_progress_monotonicity_conventions_and_errors():
    assert progress_monotonicity([0.5] * 10) == 0.0  # constant φ: defined as 0
    assert progress_monotonicity([0.5]) == 0.0  # T < 2
    assert progress_monotonicity([]) == 0.0
    with pytest.raises(ValueError, match="t=1"):
        progress_monotonicity([0.0, math.nan, 1.0])
    with pytest.raises(ValueError, match="1-D"):
        progress_monotonicity([[0.0, 1.0]])


@SETTINGS
@given(potential_lists)
def test_progress_monotonicity_matches_scipy(phi):
    t = len(phi)
    constant = t < 2 or len(set(phi)) == 1  # where scipy gives NaN, the convention is 0.0
    expected = 0.0 if constant else float(stats.spearmanr(phi, np.arange(1, t + 1) / t).statistic)
    assert progress_monotonicity(phi) == pytest.approx(expected, abs=1e-9)


# -- C_pbrs ------------------------------------------------------------------------------------------
def test_pbrs_positivity_hand_computed():
    # γ = 0.5: γφ_{t+1} − φ_t = 0.5·2 − 1 = 0 (counts, >=), 0.5 − 2 < 0, 0.2 − 1 < 0 → 1/3
    assert pbrs_positivity([1.0, 2.0, 1.0, 0.4], 0.5) == pytest.approx(1 / 3)
    # γ = 1: +1, 0 (counts), −0.5 → 2/3
    assert pbrs_positivity([0.0, 1.0, 1.0, 0.5], 1.0) == pytest.approx(2 / 3)
    # γ < 1 penalises standing still at a positive potential: 0.9·1 − 1 < 0
    assert pbrs_positivity([1.0, 1.0], 0.9) == 0.0
    assert pbrs_positivity([0.0, 0.0], 0.9) == 1.0
    assert pbrs_positivity([0.3], 0.9) == 0.0  # T < 2
    assert pbrs_positivity([], 0.9) == 0.0


@SETTINGS
@given(potential_lists, st.floats(0.0, 1.0))
def test_pbrs_positivity_matches_loop(phi, gamma):
    t = len(phi)
    expected = 0.0 if t < 2 else sum(gamma * phi[i + 1] - phi[i] >= 0 for i in range(t - 1)) / (t - 1)
    assert pbrs_positivity(phi, gamma) == expected


def test_pbrs_positivity_errors():
    for g in (-0.1, 1.1, math.nan):
        with pytest.raises(ValueError, match="gamma"):
            pbrs_positivity([0.0, 1.0], g)
    with pytest.raises(ValueError, match="finite"):
        pbrs_positivity([0.0, math.inf], 0.9)


# -- J -----------------------------------------------------------------------------------------------
def test_objective_hand_computed():
    gamma = 0.5
    w = SurrogateWeights(lambda_stage=2.0, lambda_prog=1.0, lambda_pbrs=0.5)
    # τ1: C_stage 4/5; φ ranks (1,2,4,3,5) vs time → ρ = 1 − 6·2/(5·24) = 0.9;
    #     γφ' − φ: 0.5−0 ≥ 0, 1.5−1 ≥ 0, 1−3 < 0, 2.5−2 ≥ 0 → 3/4
    tau1 = ([0.0, 1.0, 3.0, 2.0, 5.0], [0, 0, 1, 1, 2], [0, 1, 1, 1, 2])
    # τ2: C_stage 1/2; ρ = −1; 0.5·0 − 1 < 0 → 0
    tau2 = ([1.0, 0.0], [1, 1], [1, 0])
    j1 = 2.0 * 0.8 + 1.0 * 0.9 + 0.5 * 0.75
    j2 = 2.0 * 0.5 + 1.0 * -1.0 + 0.5 * 0.0
    score = surrogate_objective([tau1, tau2], gamma, w)
    assert isinstance(score, SurrogateScore)
    assert score.total == pytest.approx(j1 + j2)  # the paper's J is a sum over trajectories
    assert score.mean == pytest.approx((j1 + j2) / 2)
    assert score.mean_stage == pytest.approx((0.8 + 0.5) / 2)
    assert score.mean_prog == pytest.approx((0.9 - 1.0) / 2)
    assert score.mean_pbrs == pytest.approx(0.75 / 2)
    assert score.num_trajectories == 2
    t1 = score.per_trajectory[0]
    assert isinstance(t1, TrajectoryScore)
    assert (t1.c_stage, t1.c_prog, t1.c_pbrs, t1.length) == (
        pytest.approx(0.8),
        pytest.approx(0.9),
        0.75,
        5,
    )
    assert t1.total == pytest.approx(j1)


@SETTINGS
@given(st.lists(trajectories(), min_size=1, max_size=6), st.floats(0.0, 1.0))
def test_objective_is_sum_of_weighted_terms(trs, gamma):
    w = SurrogateWeights(0.7, 1.3, 0.4)
    score = surrogate_objective(trs, gamma, w)
    per = [(stage_alignment(p, lab), progress_monotonicity(phi), pbrs_positivity(phi, gamma)) for phi, p, lab in trs]
    expected = sum(0.7 * a + 1.3 * b + 0.4 * c for a, b, c in per)
    assert score.total == pytest.approx(expected, abs=1e-12)
    assert score.mean == pytest.approx(expected / len(trs), abs=1e-12)
    assert score.mean_prog == pytest.approx(sum(b for _, b, _ in per) / len(trs), abs=1e-12)
    assert all(s == score_trajectory(*tr, gamma, w) for s, tr in zip(score.per_trajectory, trs, strict=True))
    # Doubling the set doubles J (a sum) but leaves the mean alone.
    doubled = surrogate_objective(trs + trs, gamma, w)
    assert doubled.total == pytest.approx(2 * score.total, abs=1e-12)
    assert doubled.mean == pytest.approx(score.mean, abs=1e-12)


def test_default_weights_and_short_trajectory():
    score = surrogate_objective([([0.4], [1], [1])], 0.99)
    assert score.total == 1.0  # C_stage 1, C_prog and C_pbrs are 0 at T = 1
    assert SurrogateWeights() == SurrogateWeights(1.0, 1.0, 1.0)


def test_objective_errors():
    ok = ([0.0, 1.0], [0, 1], [0, 1])
    with pytest.raises(ValueError, match="at least one trajectory"):
        surrogate_objective([], 0.9)
    with pytest.raises(ValueError, match=r"trajectory 1: .*predicted_stages"):
        surrogate_objective([ok, ([0.0, 1.0, 2.0], [0, 1], [0, 1])], 0.9)
    with pytest.raises(ValueError, match=r"trajectory 0: .*label_stages"):
        surrogate_objective([([0.0, 1.0], [0, 1], [0])], 0.9)
    with pytest.raises(ValueError, match=r"trajectory 0: .*at least one"):
        surrogate_objective([([], [], [])], 0.9)
    with pytest.raises(ValueError, match=r"trajectory 1: potentials must be finite"):
        surrogate_objective([ok, ([0.0, math.nan], [0, 1], [0, 1])], 0.9)
    with pytest.raises(ValueError, match="expected"):
        surrogate_objective([([0.0, 1.0], [0, 1])], 0.9)
    with pytest.raises(ValueError, match="gamma"):
        surrogate_objective([ok], 1.5)


def test_weights_validation_and_frozen():
    with pytest.raises(ValueError, match="lambda_prog"):
        SurrogateWeights(lambda_prog=-1.0)
    with pytest.raises(ValueError, match="lambda_pbrs"):
        SurrogateWeights(lambda_pbrs=math.inf)
    with pytest.raises(dataclasses.FrozenInstanceError):
        SurrogateWeights().lambda_stage = 2.0  # type: ignore[misc]
