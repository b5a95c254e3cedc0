"""Numerical check of the PBRS-MS policy-invariance theorem (paper section IV-C) on random finite MDPs.

For each seed: a random episodic MDP M (stochastic transitions, continuous rewards, absorbing
terminal states), a random potential φ and milestone bonuses. The shaped augmented MDP M̃' over
(s, m) is built exactly as in the paper — m' = max(m, level(φ(s'))) deterministically, reward
R + γΦ̃(s', m') − Φ̃(s, m) with Φ̃ = φ + Ψ — with its shaping taken from the real ``PBRSMS``. Both are
solved by value iteration; every augmented state's greedy shaped action must be optimal in M.

Two terminal conventions (``flora.shaping``): ``"zero"`` (Φ̃(terminal) = 0) on MDPs with rewards
everywhere, and ``"goal"`` (Φ̃(terminal) = φ_max + Ψ(K)) on goal MDPs — reward 1 on entering a
terminal (success) state and 0 elsewhere, as in our tasks. A second test runs the same check on
shapings outside the theorem (including "goal" on MDPs that are not goal MDPs) and must find MDPs
where it fails, so the check has the power to fail.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pytest

from flora.shaping import PBRSMS

VI_TOL = 1e-11  # sup-norm change at which value iteration stops; error <= γ/(1-γ)·VI_TOL < 1e-8
CHECK_TOL = 1e-7  # slack for "optimal" comparisons; rewards are continuous, so true gaps are larger


@dataclass(frozen=True)
class Problem:
    """A random episodic MDP with a PBRS-MS shaper over it."""

    P: np.ndarray  # (S, A, S) transition probabilities
    R: np.ndarray  # (S, A, S) rewards R(s, a, s')
    gamma: float
    terminal: np.ndarray  # (S,) bool, absorbing states with value 0
    phi: np.ndarray  # (S,) potential φ(s) in [0, φ_max]
    shaper: PBRSMS


def random_problem(seed: int, goal: bool = False, terminal_potential: str | None = None) -> Problem:
    """``goal``: rewards are 1 on entering a terminal state, 0 elsewhere (else N(0, 1) everywhere).

    The shaper's terminal convention is ``"goal"`` for goal MDPs and ``"zero"`` otherwise, unless given.
    """
    rng = np.random.default_rng(seed)
    n_states = int(rng.integers(6, 13))
    n_actions = int(rng.integers(2, 5))
    terminal = np.zeros(n_states, dtype=bool)
    terminal[rng.choice(n_states, size=int(rng.integers(1, 3)), replace=False)] = True
    # Dirichlet(0.5) rows: stochastic, with a few dominant successors, as in a real task.
    P = rng.dirichlet(np.full(n_states, 0.5), size=(n_states, n_actions))
    R = rng.normal(size=(n_states, n_actions, n_states))
    if goal:
        R = np.broadcast_to(terminal.astype(float), R.shape).copy()
    gamma = float(rng.uniform(0.8, 0.99))
    k = int(rng.integers(1, 6))
    phi_max = float(rng.uniform(0.5, 3.0))
    phi = rng.uniform(0.0, phi_max, size=n_states)
    bonuses = rng.uniform(0.1, 2.0, size=k)
    convention = terminal_potential or ("goal" if goal else "zero")
    return Problem(P, R, gamma, terminal, phi, PBRSMS(gamma, k, phi_max, bonuses, convention))


def value_iteration(P: np.ndarray, R: np.ndarray, gamma: float, absorbing: np.ndarray) -> np.ndarray:
    """Q*(s, a) = Σ_x P(x|s,a) [R(s,a,x) + γ (1 − absorbing(x)) V*(x)], V* = max_a Q* (0 when absorbing)."""
    expected_r = np.einsum("sax,sax->sa", P, R)
    cont = gamma * (~absorbing)
    v = np.zeros(P.shape[0])
    for _ in range(100_000):
        q = expected_r + P @ (cont * v)
        v_new = np.where(absorbing, 0.0, q.max(axis=1))
        if np.max(np.abs(v_new - v)) < VI_TOL:
            return expected_r + P @ (cont * v_new)
        v = v_new
    raise AssertionError("value iteration did not converge")


def milestone_tables(pb: Problem) -> tuple[np.ndarray, np.ndarray]:
    """From the real shaper: m'[m, x] = max(m, level(φ(x))) and Φ̃[s, m] = φ(s) + Ψ(m) (Φ̃_T if terminal)."""
    sh = pb.shaper
    n_m = sh.num_milestones + 1
    m_next = np.array([[max(m, sh.level(p)) for p in pb.phi] for m in range(n_m)])
    full = np.array([[sh.full_potential(p, m) for m in range(n_m)] for p in pb.phi])
    full[pb.terminal] = sh.terminal_full_potential
    return m_next, full


def augment(pb: Problem, reward: np.ndarray, m_next: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The augmented MDP over i = s·(K+1) + m: P̃(x, m'|s, m, a) = P(x|s, a)·1{m' = m_next[m, x]}.

    ``reward[s, m, a, x]`` is the reward of (s, m) --a--> (x, m_next[m, x]). Returns (P̃, R̃, absorbing).
    """
    n_s, n_a, _ = pb.P.shape
    n_m = m_next.shape[0]
    s_, m_, x_ = np.meshgrid(np.arange(n_s), np.arange(n_m), np.arange(n_s), indexing="ij")
    dst = x_ * n_m + m_next[m_, x_]
    P_aug = np.zeros((n_s, n_m, n_a, n_s * n_m))
    R_aug = np.zeros_like(P_aug)
    for a in range(n_a):
        P_aug[s_, m_, a, dst] = pb.P[s_, a, x_]
        R_aug[s_, m_, a, dst] = reward[s_, m_, a, x_]
    absorbing = np.repeat(pb.terminal, n_m)
    return P_aug.reshape(n_s * n_m, n_a, -1), R_aug.reshape(n_s * n_m, n_a, -1), absorbing


def pbrs_ms_reward(pb: Problem, m_next: np.ndarray, full: np.ndarray) -> np.ndarray:
    """R(s,a,x) + γΦ̃(x, m') − Φ̃(s, m), shaped as (S, M, A, S)."""
    n_m = m_next.shape[0]
    # F[s, m, x] = γ Φ̃(x, m_next[m, x]) − Φ̃(s, m)
    nxt = full[np.arange(len(pb.phi))[None, :], m_next]  # (M, S): Φ̃(x, m_next[m, x])
    F = pb.gamma * nxt[None, :, :] - full[:, :, None]
    assert F.shape == (len(pb.phi), n_m, len(pb.phi))
    return pb.R[:, None, :, :] + F[:, :, None, :]


def shaper_in_state(sh: PBRSMS, phi_s: float, m: int) -> PBRSMS | None:
    """Drive a fresh shaper through its public API to (φ(s), m); None if unreachable (0 < m < level)."""
    if m == 0:
        sh.reset(phi_s)
        return sh
    if m < sh.level(phi_s):
        return None
    sh.reset(0.0)
    sh.step(sh.thresholds[m - 1])  # unlocks exactly milestones 1..m
    sh.step(phi_s)
    assert sh.milestone == m
    return sh


def greedy_violations(pb: Problem, reward: np.ndarray, m_next: np.ndarray) -> tuple[int, np.ndarray]:
    """Number of non-terminal (s, m) whose shaped-greedy action is suboptimal in M; also Q̃*."""
    q = value_iteration(pb.P, pb.R, pb.gamma, pb.terminal)
    v = q.max(axis=1)
    P_aug, R_aug, absorbing = augment(pb, reward, m_next)
    q_aug = value_iteration(P_aug, R_aug, pb.gamma, absorbing)
    n_m = m_next.shape[0]
    s_of = np.repeat(np.arange(len(pb.phi)), n_m)
    greedy = q_aug.argmax(axis=1)
    bad = (q[s_of, greedy] < v[s_of] - CHECK_TOL) & ~absorbing
    return int(bad.sum()), q_aug


@pytest.mark.parametrize("goal", [False, True], ids=["zero-terminal", "goal-terminal"])
@pytest.mark.parametrize("seed", range(30))
def test_pbrs_ms_preserves_optimal_policy(seed, goal):
    pb = random_problem(seed, goal=goal)
    m_next, full = milestone_tables(pb)
    reward = pbrs_ms_reward(pb, m_next, full)

    # The table is the real step(): check every transition out of every reachable (s, m).
    n_s, n_m = len(pb.phi), m_next.shape[0]
    for s in np.flatnonzero(~pb.terminal):
        for m in range(n_m):
            for x in range(n_s):
                sh = shaper_in_state(PBRSMS.from_config(pb.shaper.config), pb.phi[s], m)
                if sh is None:
                    continue
                st = sh.step(pb.phi[x], env_reward=pb.R[s, 0, x], terminal=bool(pb.terminal[x]))
                assert st.milestone == m_next[m, x]
                assert st.reward == pytest.approx(reward[s, m, 0, x], abs=1e-12)

    n_bad, q_aug = greedy_violations(pb, reward, m_next)
    assert n_bad == 0
    # Stronger, as in Ng et al.: Q̃*(s, m, a) = c·Q*(s, a) − Φ̃(s, m) for every non-terminal (s, m), with
    # c = 1 under "zero" and c = 1 + γΦ̃_T under "goal" (the success reward scaled, module docstring).
    q = value_iteration(pb.P, pb.R, pb.gamma, pb.terminal)
    scale = 1.0 + pb.gamma * pb.shaper.terminal_full_potential
    q_expected = (scale * q[:, None, :] - full[:, :, None]).reshape(n_s * n_m, -1)
    live = np.repeat(~pb.terminal, n_m)
    np.testing.assert_allclose(q_aug[live], q_expected[live], atol=CHECK_TOL)


def action_bonus(pb: Problem, m_next: np.ndarray, full: np.ndarray) -> np.ndarray:
    """R + F(s, a): a bonus of 1 for action 0, not of potential form."""
    reward = np.broadcast_to(pb.R[:, None], (len(pb.phi), m_next.shape[0], *pb.R.shape[1:])).copy()
    reward[:, :, 0, :] += 1.0
    return reward


def one_shot_milestones(pb: Problem, m_next: np.ndarray, full: np.ndarray) -> np.ndarray:
    """R + Ψ(m') − Ψ(m): each milestone's bonus paid once when unlocked (no γ, no terminal refund)."""
    sh = pb.shaper
    psi = np.array([sh.psi(m) for m in range(m_next.shape[0])])
    F = psi[m_next] - psi[:, None]  # (M, S)
    return pb.R[:, None, :, :] + F[None, :, None, :]


def terminal_bootstrapped(pb: Problem, m_next: np.ndarray, full: np.ndarray) -> np.ndarray:
    """PBRS-MS that keeps γΦ̃(s', m') on entering a terminal state (i.e. treats it as a truncation)."""
    sh = pb.shaper
    full_live = np.array([[sh.full_potential(p, m) for m in range(m_next.shape[0])] for p in pb.phi])
    nxt = full_live[np.arange(len(pb.phi))[None, :], m_next]
    F = pb.gamma * nxt[None, :, :] - full[:, :, None]
    return pb.R[:, None, :, :] + F[:, :, None, :]


def goal_terminal_without_goal_rewards(pb: Problem, m_next: np.ndarray, full: np.ndarray) -> np.ndarray:
    """PBRS-MS with Φ̃(terminal) = φ_max + Ψ(K) on an MDP with rewards everywhere (not a goal MDP)."""
    goal = PBRSMS.from_config(dataclasses.replace(pb.shaper.config, terminal_potential="goal"))
    full = full.copy()
    full[pb.terminal] = goal.terminal_full_potential
    return pbrs_ms_reward(pb, m_next, full)


@pytest.mark.parametrize(
    "shaping", [action_bonus, one_shot_milestones, terminal_bootstrapped, goal_terminal_without_goal_rewards]
)
def test_non_potential_shaping_can_change_the_optimal_policy(shaping):
    # The same check must catch a shaping outside the theorem on some MDP; otherwise it proves nothing.
    failing_seeds = []
    for seed in range(30):
        pb = random_problem(seed)
        m_next, full = milestone_tables(pb)
        n_bad, _ = greedy_violations(pb, shaping(pb, m_next, full), m_next)
        if n_bad:
            failing_seeds.append(seed)
    assert failing_seeds, f"{shaping.__name__} never changed the optimal policy over 30 MDPs"
