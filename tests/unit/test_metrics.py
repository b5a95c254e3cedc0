"""Reward-quality metrics (flora.eval.metrics): against scipy, hand-computed examples, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy import stats

from flora.eval.metrics import (
    average_ranks,
    process_alignment,
    reward_difference,
    reward_rank,
    spearman,
    value_order_correlation,
)

SETTINGS = settings(max_examples=80, deadline=None)

# Values from a small integer set produce many ties, which is where rank code goes wrong.
tied = st.integers(-3, 3).map(float)
free = st.floats(-1e6, 1e6, allow_subnormal=False)
values_1d = st.integers(0, 40).flatmap(lambda n: st.lists(st.one_of(tied, free), min_size=n, max_size=n))


def pairs(min_size: int = 0):
    return st.integers(min_size, 40).flatmap(
        lambda n: st.tuples(
            st.lists(st.one_of(tied, free), min_size=n, max_size=n),
            st.lists(st.one_of(tied, free), min_size=n, max_size=n),
        )
    )


def scipy_rho(x, y) -> float:
    """scipy's ρ with this module's convention: 0.0 where scipy says NaN (n < 2 or constant input)."""
    if len(x) < 2 or len(set(x)) == 1 or len(set(y)) == 1:
        return 0.0
    return float(stats.spearmanr(x, y).statistic)


@SETTINGS
@given(values_1d)
def test_average_ranks_match_scipy(x):
    np.testing.assert_array_equal(average_ranks(np.array(x, dtype=float)), stats.rankdata(x, method="average"))


@SETTINGS
@given(pairs())
def test_spearman_matches_scipy(xy):
    x, y = xy
    rho = spearman(x, y)
    assert rho == pytest.approx(scipy_rho(x, y), abs=1e-9)
    assert -1.0 <= rho <= 1.0
    assert spearman(y, x) == pytest.approx(rho, abs=1e-12)


def test_spearman_conventions_and_errors():
    assert spearman([], []) == 0.0
    assert spearman([1.0], [2.0]) == 0.0
    assert spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]) == 0.0
    assert spearman([1.0, 2.0, 3.0], [5.0, 5.0, 5.0]) == 0.0
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == 1.0
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == -1.0
    # ρ = 1 − 6Σd²/(n(n²−1)) without ties: ranks (1,2,4,3) vs (1,2,3,4) → 1 − 12/60
    assert spearman([0.0, 1.0, 3.0, 2.0], [1, 2, 3, 4]) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="equal lengths"):
        spearman([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        spearman([1.0, float("nan")], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        spearman([1.0, 2.0], [float("inf"), 2.0])
    with pytest.raises(ValueError, match="1-D"):
        spearman([[1.0, 2.0]], [[1.0, 2.0]])


@SETTINGS
@given(values_1d)
def test_process_alignment_is_rho_against_time(values):
    assert process_alignment(values) == pytest.approx(scipy_rho(values, list(range(len(values)))), abs=1e-9)


def test_process_alignment_examples():
    assert process_alignment([0.1, 0.2, 0.5, 0.9]) == 1.0
    assert process_alignment([3.0, 2.0, 1.0]) == -1.0
    assert process_alignment([0.0, 2.0, 1.0]) == pytest.approx(0.5)  # 1 − 6·2/(3·8)
    assert process_alignment([0.7] * 5) == 0.0
    assert process_alignment([0.7]) == 0.0


@SETTINGS
@given(pairs(min_size=2))
def test_reward_rank_matches_scipy(xy):
    scores, returns = xy
    assert reward_rank(scores, returns) == pytest.approx(scipy_rho(scores, returns), abs=1e-9)


def test_reward_rank_errors():
    with pytest.raises(ValueError, match="reference_returns"):
        reward_rank([1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="scores"):
        reward_rank([1.0, float("nan")], [1.0, 2.0])


def test_reward_difference_hand_computed():
    # min 2, max 10 → normalised (0, 0.25, 0.5, 1); success mean (0.25 + 1)/2, failure mean 0.25.
    assert reward_difference([2.0, 4.0, 6.0, 10.0], [False, True, False, True]) == pytest.approx(0.375)
    assert reward_difference([0.0, 1.0], [True, False]) == -1.0
    assert reward_difference([5.0, -5.0, -5.0], np.array([1, 0, 0])) == 1.0
    assert reward_difference([3.0, 3.0, 3.0], [True, False, True]) == 0.0


@SETTINGS
@given(
    st.integers(2, 30).flatmap(
        lambda n: st.tuples(
            st.lists(st.floats(-100, 100), min_size=n, max_size=n),
            st.lists(st.booleans(), min_size=n, max_size=n).filter(lambda f: 0 < sum(f) < len(f)),
            st.floats(0.01, 100.0),
            st.floats(-100.0, 100.0),
        )
    )
)
def test_reward_difference_properties(args):
    scores, success, scale, shift = args
    d = reward_difference(scores, success)
    s = np.array(scores)
    f = np.array(success)
    lo, hi = s.min(), s.max()
    expected = 0.0 if hi == lo else ((s[f] - lo) / (hi - lo)).mean() - ((s[~f] - lo) / (hi - lo)).mean()
    assert d == pytest.approx(expected, abs=1e-12)
    assert -1.0 <= d <= 1.0
    assert reward_difference(scores, [not b for b in success]) == pytest.approx(-d, abs=1e-12)
    if hi - lo > 1e-3:  # min-max normalisation makes it invariant to positive affine rescaling
        assert reward_difference(s * scale + shift, success) == pytest.approx(d, abs=1e-6)


def test_reward_difference_errors():
    with pytest.raises(ValueError, match="both classes"):
        reward_difference([1.0, 2.0], [True, True])
    with pytest.raises(ValueError, match="both classes"):
        reward_difference([1.0, 2.0], [0, 0])
    with pytest.raises(ValueError, match="both classes"):
        reward_difference([], [])
    with pytest.raises(ValueError, match="shape"):
        reward_difference([1.0, 2.0], [True])
    with pytest.raises(ValueError, match="booleans"):
        reward_difference([1.0, 2.0], [1, 2])
    with pytest.raises(ValueError, match="finite"):
        reward_difference([1.0, float("nan")], [True, False])


@SETTINGS
@given(st.integers(2, 40).flatmap(lambda n: st.tuples(st.permutations(range(n)), hnp.arrays(float, n, elements=free))))
def test_value_order_correlation_with_shuffled_frames(args):
    perm, noise = args
    order = np.array(perm)
    # A perfect value model, whatever the shuffle: values increase with true time.
    assert value_order_correlation(np.exp(order / len(order)), order) == pytest.approx(1.0)
    assert value_order_correlation(-order * 2.0, order) == pytest.approx(-1.0)
    assert value_order_correlation(noise, order) == pytest.approx(scipy_rho(list(noise), list(order)), abs=1e-9)


def test_value_order_correlation_default_order_and_errors():
    assert value_order_correlation([0.0, 0.1, 0.3, 0.2]) == pytest.approx(0.8)
    assert value_order_correlation([0.0, 0.1, 0.3, 0.2]) == process_alignment([0.0, 0.1, 0.3, 0.2])
    assert value_order_correlation([0.4, 0.4]) == 0.0
    with pytest.raises(ValueError, match="order"):
        value_order_correlation([0.0, 0.1], [0, 1, 2])
    with pytest.raises(ValueError, match="values"):
        value_order_correlation([0.0, math.nan])
