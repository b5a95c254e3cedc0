"""PBRS-MS (flora.shaping): the shaped-reward equation term by term, milestones, Ψ, telescoping,
the terminal convention and misuse errors.

The reference values here are computed the straightforward way (list comprehensions, math.fsum),
independently of the implementation's bisect / prefix tables.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flora.shaping import PBRSMS, PBRSMSConfig, ShapedStep, shape_trajectory

SETTINGS = settings(max_examples=60, deadline=None)


# -- independent reference -------------------------------------------------------------------------
def ref_level(phi: float, k: int, phi_max: float) -> int:
    """max{k : φ >= (k/K)·φ_max}, 0 if none, by enumeration."""
    return max([j for j in range(1, k + 1) if phi >= j / k * phi_max], default=0)


def ref_psi(bonuses: list[float], m: int) -> float:
    """Ψ(m) = Σ_{k<=m} R̂_k."""
    return math.fsum(bonuses[:m])


@st.composite
def episodes(draw, max_len: int = 25):
    """A shaper configuration plus an episode: potentials φ(s_0..s_N) and rewards R_0..R_{N-1}."""
    k = draw(st.integers(1, 6))
    gamma = draw(st.floats(0.0, 1.0))
    phi_max = draw(st.floats(0.1, 10.0))
    bonuses = draw(st.lists(st.floats(0.01, 5.0), min_size=k, max_size=k))
    n = draw(st.integers(1, max_len))
    # Potentials range past both ends of [0, φ_max], and hit the thresholds exactly sometimes.
    free = st.floats(-0.5 * phi_max, 1.5 * phi_max)
    exact = st.integers(0, k).map(lambda j: j / k * phi_max)
    phis = draw(st.lists(st.one_of(free, exact), min_size=n + 1, max_size=n + 1))
    rewards = draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n))
    terminal = draw(st.sampled_from(["goal", "zero"]))
    return PBRSMSConfig(gamma, k, phi_max, bonuses, terminal), phis, rewards


def run(cfg: PBRSMSConfig, phis, rewards, terminal_last=False) -> list[ShapedStep]:
    shaper = PBRSMS.from_config(cfg)
    shaper.reset(phis[0])
    n = len(rewards)
    return [shaper.step(phis[t + 1], rewards[t], terminal=terminal_last and t == n - 1) for t in range(n)]


def close(a: float, b: float, scale: float = 1.0) -> bool:
    return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12 * max(1.0, scale))


# -- the equation ----------------------------------------------------------------------------------
@SETTINGS
@given(episodes())
def test_step_matches_equation_term_by_term(ep):
    cfg, phis, rewards = ep
    k, g, bon = cfg.num_milestones, cfg.gamma, list(cfg.bonuses)
    m = 0
    for t, s in enumerate(run(cfg, phis, rewards)):
        m_next = max(m, ref_level(phis[t + 1], k, cfg.phi_max))
        local = g * phis[t + 1] - phis[t]
        glob = g * ref_psi(bon, m_next) - ref_psi(bon, m)
        scale = abs(phis[t]) + abs(phis[t + 1]) + sum(bon)
        assert s.milestone == m_next
        assert s.new_milestones == m_next - m
        assert close(s.local, local, scale)
        assert close(s.global_, glob, scale)
        assert close(s.reward, rewards[t] + local + glob, scale)
        assert s.potential == phis[t + 1]
        assert s.env_reward == rewards[t]
        m = m_next


@SETTINGS
@given(episodes())
def test_milestone_is_monotone_and_bounded(ep):
    cfg, phis, rewards = ep
    ms = [0] + [s.milestone for s in run(cfg, phis, rewards)]
    assert all(0 <= m <= cfg.num_milestones for m in ms)
    assert all(b >= a for a, b in itertools.pairwise(ms))
    # m_N is the highest level ever reached after s_0 (m_0 = 0 ignores φ(s_0)).
    assert ms[-1] == max(ref_level(p, cfg.num_milestones, cfg.phi_max) for p in phis[1:])


@SETTINGS
@given(
    st.integers(1, 8).flatmap(
        lambda k: st.tuples(
            st.just(k),
            st.floats(0.1, 10.0),
            st.lists(st.floats(0.01, 5.0), min_size=k, max_size=k),
            st.floats(-20.0, 20.0),
        )
    )
)
def test_level_and_psi(args):
    k, phi_max, bonuses, phi = args
    sh = PBRSMS(0.9, k, phi_max, bonuses)
    assert sh.level(phi) == ref_level(phi, k, phi_max)
    for j in range(1, k + 1):
        thr = j / k * phi_max
        assert sh.level(thr) == j  # reaching κ_j φ_max exactly counts (>=)
        assert sh.level(np.nextafter(thr, -np.inf)) == j - 1
    psis = [sh.psi(m) for m in range(k + 1)]
    assert psis[0] == 0.0
    assert all(close(psis[m], ref_psi(bonuses, m), sum(bonuses)) for m in range(k + 1))
    assert all(b > a for a, b in itertools.pairwise(psis))  # bonuses > 0 ⇒ Ψ strictly increasing
    assert sh.thresholds[-1] == phi_max


def test_scalar_bonus_broadcasts():
    sh = PBRSMS(0.99, 4, 2.0, 0.5)
    assert sh.bonuses == (0.5, 0.5, 0.5, 0.5)
    assert [sh.psi(m) for m in range(5)] == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert sh.thresholds == (0.5, 1.0, 1.5, 2.0)


def test_hand_computed_episode():
    # K=2, φ_max=1, R̂=(1, 3), γ=0.5. φ: 0.0 → 0.6 → 0.2 → 1.0 (truncated, not terminal).
    sh = PBRSMS(0.5, 2, 1.0, [1.0, 3.0])
    sh.reset(0.0)
    s1 = sh.step(0.6)  # m 0→1: local 0.3, global 0.5·1 − 0 = 0.5
    assert (s1.milestone, s1.new_milestones) == (1, 1)
    assert s1.local == pytest.approx(0.3) and s1.global_ == pytest.approx(0.5)
    s2 = sh.step(0.2, env_reward=1.0)  # m stays 1: local 0.1 − 0.6, global 0.5 − 1
    assert (s2.milestone, s2.new_milestones) == (1, 0)
    assert s2.local == pytest.approx(-0.5) and s2.global_ == pytest.approx(-0.5)
    assert s2.reward == pytest.approx(0.0)
    s3 = sh.step(1.0)  # m 1→2: local 0.5 − 0.2, global 0.5·4 − 1
    assert (s3.milestone, s3.new_milestones) == (2, 1)
    assert s3.local == pytest.approx(0.3) and s3.global_ == pytest.approx(1.0)
    assert sh.milestone == 2 and sh.potential == 1.0 and not sh.done


# -- telescoping (section IV-C) --------------------------------------------------------------------
@SETTINGS
@given(episodes())
def test_telescoping_local_and_full(ep):
    cfg, phis, rewards = ep
    g, n = cfg.gamma, len(rewards)
    steps = run(cfg, phis, rewards)
    disc = [g**t for t in range(n)]
    env_ret = math.fsum(d * r for d, r in zip(disc, rewards, strict=True))
    scale = sum(abs(p) for p in phis) + sum(abs(r) for r in rewards) + sum(cfg.bonuses)
    # Σ γ^t (R_t + γφ(s_{t+1}) − φ(s_t)) = Σ γ^t R_t + γ^N φ(s_N) − φ(s_0)
    local_ret = math.fsum(d * (r + s.local) for d, r, s in zip(disc, rewards, steps, strict=True))
    assert math.isclose(local_ret, env_ret + g**n * phis[-1] - phis[0], rel_tol=1e-9, abs_tol=1e-9 * scale)
    # and with Ψ: Σ γ^t R'_t = Σ γ^t R_t + γ^N Φ̃(s_N, m_N) − Φ̃(s_0, m_0), m_0 = 0
    full_ret = math.fsum(d * s.reward for d, s in zip(disc, steps, strict=True))
    psi_n = ref_psi(list(cfg.bonuses), steps[-1].milestone)
    expected = env_ret + g**n * (phis[-1] + psi_n) - (phis[0] + 0.0)
    assert math.isclose(full_ret, expected, rel_tol=1e-9, abs_tol=1e-9 * scale)


# -- terminal convention ---------------------------------------------------------------------------
@SETTINGS
@given(episodes())
def test_terminated_return_telescopes_to_the_terminal_potential(ep):
    cfg, phis, rewards = ep
    g, n = cfg.gamma, len(rewards)
    steps = run(cfg, phis, rewards, terminal_last=True)
    full_ret = math.fsum(g**t * s.reward for t, s in enumerate(steps))
    env_ret = math.fsum(g**t * r for t, r in enumerate(rewards))
    scale = sum(abs(p) for p in phis) + sum(abs(r) for r in rewards) + sum(cfg.bonuses)
    prev_phi = phis[-2]
    prev_m = steps[-2].milestone if n > 1 else 0
    last = steps[-1]
    if cfg.terminal_potential == "zero":
        # Φ̃(terminal) = 0 ⇒ Σ γ^t R'_t = Σ γ^t R_t − φ(s_0) − Ψ(m_0), independent of where it ended.
        assert math.isclose(full_ret, env_ret - phis[0] - 0.0, rel_tol=1e-9, abs_tol=1e-9 * scale)
        assert last.local == -prev_phi
        assert close(last.global_, -ref_psi(list(cfg.bonuses), prev_m), sum(cfg.bonuses))
    else:
        # Φ̃(terminal) = φ_max + Ψ(K) ⇒ Σ γ^t R'_t = Σ γ^t R_t + γ^n Φ̃_T − φ(s_0).
        top = cfg.phi_max + ref_psi(list(cfg.bonuses), cfg.num_milestones)
        scale += top
        assert math.isclose(full_ret, env_ret + g**n * top - phis[0], rel_tol=1e-9, abs_tol=1e-9 * scale)
        assert close(last.local, g * cfg.phi_max - prev_phi, scale)
        assert close(last.global_, g * (top - cfg.phi_max) - ref_psi(list(cfg.bonuses), prev_m), scale)
    # The milestone reported on the terminal step is still the updated m_{t+1}.
    assert last.milestone == max(prev_m, ref_level(phis[-1], cfg.num_milestones, cfg.phi_max))


def test_terminal_vs_truncation_on_the_same_step():
    sh = PBRSMS(0.9, 2, 1.0, 2.0, terminal_potential="zero")
    sh.reset(0.4)
    trunc = sh.step(0.8, env_reward=1.0, terminal=False)
    assert trunc.local == pytest.approx(0.9 * 0.8 - 0.4)
    assert trunc.global_ == pytest.approx(0.9 * 2.0)
    sh.reset(0.4)
    term = sh.step(0.8, env_reward=1.0, terminal=True)
    assert (term.local, term.global_, term.milestone) == (-0.4, 0.0, 1)
    assert term.reward == pytest.approx(0.6)
    assert sh.done
    with pytest.raises(RuntimeError, match="terminal"):
        sh.step(0.1)
    sh.reset(0.0)  # a new episode starts cleanly
    assert not sh.done and sh.milestone == 0
    assert sh.step(0.0).reward == 0.0


def test_goal_terminal_pays_the_way_to_the_top():
    # The default: success is absorbing at φ_max + Ψ(K) = 1 + 4, so reaching it from φ = 0.4, m = 0
    # pays R + γ·1 − 0.4 + γ·4 − 0: never less than R for a potential inside [0, φ_max].
    sh = PBRSMS(0.9, 2, 1.0, 2.0)
    assert sh.config.terminal_potential == "goal" and sh.terminal_full_potential == 5.0
    sh.reset(0.4)
    term = sh.step(0.8, env_reward=1.0, terminal=True)
    assert term.local == pytest.approx(0.9 - 0.4)
    assert term.global_ == pytest.approx(0.9 * 4.0)
    assert term.milestone == 1 and sh.done
    # Hovering just short of success (truncation) never pays more than that success step.
    sh.reset(0.4)
    hover = sh.step(0.99, env_reward=0.0, terminal=False)
    assert hover.reward < term.reward


def test_terminal_potential_must_be_known():
    with pytest.raises(ValueError, match="terminal_potential"):
        PBRSMSConfig(0.9, 2, 1.0, 1.0, "ceiling")


# -- shape_trajectory runs the same loop -----------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(episodes(), st.booleans())
def test_shape_trajectory_equals_step_loop(ep, terminal_last):
    cfg, phis, rewards = ep
    steps = run(cfg, phis, rewards, terminal_last=terminal_last)
    shaper = PBRSMS.from_config(cfg)
    shaper.reset(123.0)
    out = shape_trajectory(shaper, np.array(phis), rewards, terminal_last=terminal_last)
    assert shaper.potential == 123.0  # the given shaper's own episode is left alone
    assert set(out) == {"reward", "local", "global_", "milestone"}
    assert all(len(v) == len(phis) - 1 for v in out.values())
    assert out["milestone"].dtype == np.int64
    np.testing.assert_array_equal(out["reward"], [s.reward for s in steps])
    np.testing.assert_array_equal(out["local"], [s.local for s in steps])
    np.testing.assert_array_equal(out["global_"], [s.global_ for s in steps])
    np.testing.assert_array_equal(out["milestone"], [s.milestone for s in steps])
    same = shape_trajectory(cfg, phis, rewards, terminal_last=terminal_last)
    np.testing.assert_array_equal(same["reward"], out["reward"])


def test_shape_trajectory_defaults_and_errors():
    cfg = PBRSMSConfig(0.5, 2, 1.0, 1.0)
    out = shape_trajectory(cfg, [0.0, 1.0])  # env rewards default to 0
    assert out["reward"][0] == pytest.approx(0.5 * 1.0 + 0.5 * 2.0)
    assert all(len(v) == 0 for v in shape_trajectory(cfg, [0.3]).values())
    with pytest.raises(ValueError, match="potentials"):
        shape_trajectory(cfg, [])
    with pytest.raises(ValueError, match="env_rewards"):
        shape_trajectory(cfg, [0.0, 0.1, 0.2], [1.0])
    with pytest.raises(ValueError, match="phi_next"):
        shape_trajectory(cfg, [0.0, float("nan")])
    with pytest.raises(ValueError, match="PBRSMS or PBRSMSConfig"):
        shape_trajectory({"gamma": 0.5}, [0.0, 1.0])  # type: ignore[arg-type]


# -- validation and misuse -------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gamma": -0.1}, "gamma"),
        ({"gamma": 1.01}, "gamma"),
        ({"gamma": float("nan")}, "gamma"),
        ({"num_milestones": 0}, "num_milestones"),
        ({"num_milestones": 2.0}, "num_milestones"),
        ({"num_milestones": True}, "num_milestones"),
        ({"phi_max": 0.0}, "phi_max"),
        ({"phi_max": -1.0}, "phi_max"),
        ({"phi_max": float("inf")}, "phi_max"),
        ({"bonuses": 0.0}, "bonuses"),
        ({"bonuses": -1.0}, "bonuses"),
        ({"bonuses": [1.0, 2.0]}, "3"),
        ({"bonuses": [1.0, 0.0, 1.0]}, r"bonuses\[2\]"),
        ({"bonuses": [1.0, float("nan"), 1.0]}, "finite"),
        ({"bonuses": "abc"}, "bonuses"),
    ],
)
def test_invalid_arguments(kwargs, match):
    args = {"gamma": 0.9, "num_milestones": 3, "phi_max": 1.0, "bonuses": 1.0} | kwargs
    with pytest.raises(ValueError, match=match):
        PBRSMS(**args)
    with pytest.raises(ValueError, match=match):
        PBRSMSConfig(**args)


def test_valid_edge_arguments():
    PBRSMS(0.0, 1, 1e-3, 1e-6)
    sh = PBRSMS(1.0, np.int64(3), np.float32(2.0), np.array([1.0, 2.0, 3.0]))
    assert sh.num_milestones == 3 and isinstance(sh.num_milestones, int)
    assert sh.bonuses == (1.0, 2.0, 3.0)
    assert dataclasses.is_dataclass(sh.config) and sh.config == PBRSMSConfig(1.0, 3, 2.0, (1.0, 2.0, 3.0))


def test_misuse_errors():
    sh = PBRSMS(0.9, 3, 1.0, 1.0)
    with pytest.raises(RuntimeError, match="before reset"):
        sh.step(0.5)
    with pytest.raises(ValueError, match="phi0"):
        sh.reset(float("nan"))
    sh.reset(0.0)
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError, match="phi_next"):
            sh.step(bad)
        with pytest.raises(ValueError, match="env_reward"):
            sh.step(0.5, env_reward=bad)
    assert sh.milestone == 0 and sh.potential == 0.0  # a rejected step changes nothing
    with pytest.raises(ValueError, match="milestone index"):
        sh.psi(4)
    with pytest.raises(ValueError, match="milestone index"):
        sh.psi(-1)
    with pytest.raises(ValueError, match="phi"):
        sh.level(float("nan"))


def test_scalar_types_accepted_and_rejected():
    sh = PBRSMS(0.5, 2, 1.0, np.asarray(1.0))
    assert sh.bonuses == (1.0, 1.0)
    sh.reset(np.float32(0.0))
    s = sh.step(np.asarray(1.0), env_reward=True)  # a 0-d array potential, a bool success reward
    assert (s.potential, s.env_reward, s.milestone) == (1.0, 1.0, 2)
    assert isinstance(s.reward, float) and isinstance(s.milestone, int)
    for bad in ("0.5", np.array([0.5, 0.6]), 1j, None):
        with pytest.raises(ValueError, match="phi_next must be a real number"):
            sh.step(bad)  # type: ignore[arg-type]


def test_shaped_step_is_frozen():
    sh = PBRSMS(0.9, 1, 1.0, 1.0)
    sh.reset(0.0)
    s = sh.step(1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.reward = 0.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        sh.config.gamma = 0.5  # type: ignore[misc]
