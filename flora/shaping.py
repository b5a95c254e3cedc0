"""PBRS-MS: potential-based reward shaping with milestones (paper section IV-C).

Definitions (``K`` milestones, discount ``γ``, potential ceiling ``φ_max``, bonuses ``R̂_1..R̂_K > 0``):

- thresholds ``κ_k = k / K`` for ``k = 1..K``; a state *reaches* milestone ``k`` when
  ``φ(s) >= κ_k · φ_max`` (computed as ``(k / K) * φ_max``);
- ``level(φ) = max{k in 1..K : φ >= κ_k · φ_max}``, and ``0`` when no threshold is reached;
- the milestone index is monotone: ``m_0 = 0`` and ``m_{t+1} = max(m_t, level(φ(s_{t+1})))``.
  ``m_0 = 0`` holds even when ``φ(s_0)`` is already above a threshold (as in the paper): the first
  step then unlocks those milestones;
- the global potential ``Ψ(m) = Σ_{k=1}^{m} R̂_k`` (so ``Ψ(0) = 0``);
- the shaped reward (eq. ``final_shaped_reward``)::

      R'_t = R_t + [γ φ(s_{t+1}) − φ(s_t)] + [γ Ψ(m_{t+1}) − Ψ(m_t)]
                    └──── local PBRS ────┘   └──── global MS ─────┘

  which is PBRS over the augmented state ``(s, m)`` with the full potential
  ``Φ̃(s, m) = φ(s) + Ψ(m)``. That is what makes the optimal policy of the shaped augmented MDP
  optimal in the original MDP (the paper's theorem; Ng, Harada & Russell 1999).

Terminal conventions
--------------------
A step with ``terminal=True`` enters an absorbing state; its full potential ``Φ̃_T`` is fixed by
``PBRSMSConfig.terminal_potential``, the same for every terminal state and milestone:

- ``"goal"`` (the default, and what every FLORA node uses): the terminal state is the task's success,
  the top of the potential: ``Φ̃_T = φ_max + Ψ(K)``. On that step ``local = γφ_max − φ(s_t)`` and
  ``global_ = γΨ(K) − Ψ(m_t)``, both >= 0 for a potential inside its range. The shaped return of a
  terminated episode telescopes to ``Σ_t γ^t R_t + γ^T Φ̃_T − Φ̃(s_0)``. When success is the only
  termination and the only environment reward is ``R = 1`` on the success step (our tasks), that is
  the original return with the success reward scaled by ``1 + γΦ̃_T`` minus a constant, so
  ``Q̃*(s, m, a) = (1 + γΦ̃_T)·Q*(s, a) − Φ̃(s, m)`` and the optimal policy is unchanged
  (``tests/unit/test_invariance.py`` checks it on random goal MDPs).
- ``"zero"``: ``Φ̃_T = 0`` (Ng, Harada & Russell 1999; Grzes 2017), invariant in *any* episodic MDP
  (terminal rewards of any sign, several kinds of termination): on that step ``local = −φ(s_t)``
  and ``global_ = −Ψ(m_t)``, and the shaped return is ``Σ_t γ^t R_t − φ(s_0) − Ψ(m_0)``.

Why "goal" by default, measured: with "zero" the success step pays ``1 − Φ̃(s_t)``, negative once the
potential and milestones are near their top, while staying just short of success costs only
``(1 − γ)Φ̃`` per step. Before the critic has propagated that small cost over ~1/(1 − γ) steps it
values success below hovering beside it; RLPD with the privileged dense potential then learned
slower than with the sparse reward alone, and a learned potential drifted away from success.

In both, ``phi_next`` only updates the reported milestone ``m_{t+1}`` and ``potential`` on a
terminal step. A time-limit *truncation* is not terminal: call ``step(..., terminal=False)`` so the
shaped reward keeps ``γΦ̃(s_{t+1}, m_{t+1})`` — the learner bootstraps from ``s_{t+1}`` there, and the
shaping must match that bootstrap (the same split as termination vs truncation in the learner).

One step loop
-------------
:class:`PBRSMS` is the single implementation. The reward node calls it online step by step;
:func:`shape_trajectory` runs the same loop over a recorded sequence of potentials (offline replay,
tests, benchmarks), so a fix is never made twice.
"""

from __future__ import annotations

import bisect
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["PBRSMS", "TERMINAL_POTENTIALS", "PBRSMSConfig", "ShapedStep", "shape_trajectory"]

TERMINAL_POTENTIALS = ("goal", "zero")
"""The values of :attr:`PBRSMSConfig.terminal_potential`."""


def _check_finite(name: str, value: float) -> float:
    """``value`` as a Python float; ValueError naming it when it is not a real scalar or is NaN/±inf.

    Accepts anything ``float()`` takes except text and non-scalar arrays, so numpy scalars, 0-d arrays
    and a bool success flag (R in {0, 1}) pass.
    """
    if isinstance(value, str | bytes) or (isinstance(value, np.ndarray) and value.ndim != 0):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def _normalise_bonuses(bonuses: float | Sequence[float], num_milestones: int) -> tuple[float, ...]:
    """Broadcast one bonus to all K milestones, or check K given ones; each must be positive and finite."""
    scalar = isinstance(bonuses, numbers.Real) and not isinstance(bonuses, bool)
    if scalar or (isinstance(bonuses, np.ndarray) and bonuses.ndim == 0):
        values = [bonuses] * num_milestones
    elif isinstance(bonuses, np.ndarray):
        values = bonuses.reshape(-1).tolist()
    elif isinstance(bonuses, Sequence) and not isinstance(bonuses, str | bytes):
        values = list(bonuses)
    else:
        raise ValueError(f"bonuses must be a positive number or a sequence of {num_milestones}, got {bonuses!r}")
    if len(values) != num_milestones:
        raise ValueError(f"bonuses has {len(values)} values but num_milestones is {num_milestones}")
    out = []
    for k, b in enumerate(values, start=1):
        v = _check_finite(f"bonuses[{k}] (R̂_{k})", b)
        if v <= 0.0:
            raise ValueError(f"bonuses[{k}] (R̂_{k}) must be > 0, got {v}")
        out.append(v)
    return tuple(out)


@dataclass(frozen=True)
class PBRSMSConfig:
    """Parameters of PBRS-MS; validated on construction (ValueError with the offending field)."""

    gamma: float
    """Discount factor γ in [0, 1]; must equal the learner's discount or invariance is lost."""
    num_milestones: int
    """Number of milestones K >= 1; thresholds are κ_k·φ_max with κ_k = k/K."""
    phi_max: float
    """Potential ceiling φ_max > 0, the top of the range [0, φ_max] that the milestones partition."""
    bonuses: float | Sequence[float]
    """Milestone bonuses R̂_1..R̂_K > 0: one number for all K, or K numbers. Stored as a tuple of K floats."""
    terminal_potential: str = "goal"
    """Full potential of the absorbing state a terminal step enters: ``"goal"`` = φ_max + Ψ(K) (success is
    the only termination), ``"zero"`` = 0 (any episodic MDP). See the module docstring."""

    def __post_init__(self) -> None:
        gamma = _check_finite("gamma", self.gamma)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        k = self.num_milestones
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or int(k) < 1:
            raise ValueError(f"num_milestones must be an integer >= 1, got {k!r}")
        phi_max = _check_finite("phi_max", self.phi_max)
        if phi_max <= 0.0:
            raise ValueError(f"phi_max must be > 0, got {phi_max}")
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(self, "num_milestones", int(k))
        object.__setattr__(self, "phi_max", phi_max)
        object.__setattr__(self, "bonuses", _normalise_bonuses(self.bonuses, int(k)))
        if self.terminal_potential not in TERMINAL_POTENTIALS:
            raise ValueError(
                f"terminal_potential must be one of {TERMINAL_POTENTIALS}, got {self.terminal_potential!r}"
            )


@dataclass(frozen=True)
class ShapedStep:
    """The outcome of one PBRS-MS step ``(s_t, m_t) → (s_{t+1}, m_{t+1})``."""

    reward: float
    """R'_t = env_reward + local + global_."""
    local: float
    """Local PBRS term γφ(s_{t+1}) − φ(s_t) (−φ(s_t) on a terminal step)."""
    global_: float
    """Global milestone term γΨ(m_{t+1}) − Ψ(m_t) (−Ψ(m_t) on a terminal step)."""
    milestone: int
    """The updated milestone index m_{t+1} in [0, K] (reported also on a terminal step)."""
    potential: float
    """φ(s_{t+1}) as given (``phi_next``)."""
    env_reward: float
    """The environment's reward R_t as given."""
    new_milestones: int
    """m_{t+1} − m_t: how many milestones this step unlocked (>= 0)."""


class PBRSMS:
    """Stateful PBRS-MS shaper for one episode at a time (definitions in the module docstring).

    Use: ``reset(φ(s_0))`` at the start of an episode, then ``step(φ(s_{t+1}), R_t, terminal)`` once
    per transition. After a terminal step the episode is over: ``step`` raises until ``reset``.
    """

    def __init__(
        self,
        gamma: float,
        num_milestones: int,
        phi_max: float,
        bonuses: float | Sequence[float],
        terminal_potential: str = "goal",
    ) -> None:
        self.config = PBRSMSConfig(gamma, num_milestones, phi_max, bonuses, terminal_potential)
        cfg = self.config
        # (k / K) * φ_max, spelled exactly as in the definition so level() matches it bit for bit;
        # the list is non-decreasing, so bisect gives max{k : φ >= κ_k φ_max}.
        self._thresholds: tuple[float, ...] = tuple(
            (k / cfg.num_milestones) * cfg.phi_max for k in range(1, cfg.num_milestones + 1)
        )
        # Ψ(0..K), each prefix summed with fsum so it is the correctly rounded Σ_{k<=m} R̂_k.
        self._psi: tuple[float, ...] = tuple(math.fsum(cfg.bonuses[:m]) for m in range(cfg.num_milestones + 1))
        self._bonuses: tuple[float, ...] = tuple(cfg.bonuses)
        # (φ, Ψ) parts of the absorbing state's full potential Φ̃_T.
        self._terminal = (cfg.phi_max, self._psi[-1]) if cfg.terminal_potential == "goal" else (0.0, 0.0)
        self._phi: float | None = None
        self._milestone = 0
        self._done = False

    @classmethod
    def from_config(cls, config: PBRSMSConfig) -> PBRSMS:
        """Build a shaper from a validated :class:`PBRSMSConfig`."""
        return cls(config.gamma, config.num_milestones, config.phi_max, config.bonuses, config.terminal_potential)

    # -- read-only views ---------------------------------------------------------------------------
    @property
    def gamma(self) -> float:
        """Discount factor γ."""
        return self.config.gamma

    @property
    def num_milestones(self) -> int:
        """Number of milestones K."""
        return self.config.num_milestones

    @property
    def phi_max(self) -> float:
        """Potential ceiling φ_max."""
        return self.config.phi_max

    @property
    def bonuses(self) -> tuple[float, ...]:
        """Milestone bonuses (R̂_1, ..., R̂_K)."""
        return self._bonuses

    @property
    def terminal_full_potential(self) -> float:
        """Φ̃ of the absorbing terminal state: φ_max + Ψ(K) under "goal", 0 under "zero"."""
        return sum(self._terminal)

    @property
    def thresholds(self) -> tuple[float, ...]:
        """Milestone thresholds (κ_1 φ_max, ..., κ_K φ_max)."""
        return self._thresholds

    @property
    def milestone(self) -> int:
        """Current milestone index m_t (0 before the first step)."""
        return self._milestone

    @property
    def potential(self) -> float | None:
        """Current potential φ(s_t); None before the first ``reset``."""
        return self._phi

    @property
    def done(self) -> bool:
        """True after a terminal step, until the next ``reset``."""
        return self._done

    # -- the definitions ---------------------------------------------------------------------------
    def level(self, phi: float) -> int:
        """``max{k in 1..K : φ >= (k/K)·φ_max}``, 0 if none; any finite φ (below 0 → 0, above φ_max → K)."""
        return bisect.bisect_right(self._thresholds, _check_finite("phi", phi))

    def psi(self, m: int) -> float:
        """Global potential Ψ(m) = Σ_{k=1}^{m} R̂_k for an integer m in [0, K]."""
        if isinstance(m, bool) or not isinstance(m, numbers.Integral) or not 0 <= int(m) <= self.num_milestones:
            raise ValueError(f"milestone index must be an integer in [0, {self.num_milestones}], got {m!r}")
        return self._psi[int(m)]

    def full_potential(self, phi: float, m: int) -> float:
        """Φ̃(s, m) = φ(s) + Ψ(m) of a non-terminal augmented state (terminal: :attr:`terminal_full_potential`)."""
        return _check_finite("phi", phi) + self.psi(m)

    # -- the episode loop --------------------------------------------------------------------------
    def reset(self, phi0: float) -> None:
        """Start an episode at ``s_0``: φ(s_0) = ``phi0`` and m_0 = 0."""
        self._phi = _check_finite("phi0", phi0)
        self._milestone = 0
        self._done = False

    def step(self, phi_next: float, env_reward: float = 0.0, terminal: bool = False) -> ShapedStep:
        """Shape one transition into ``s_{t+1}`` with potential ``phi_next`` and environment reward R_t.

        ``terminal=True`` means ``s_{t+1}`` is absorbing (Φ̃ = :attr:`terminal_full_potential` there, see
        the module docstring); a time-limit truncation must pass ``terminal=False``.
        """
        if self._phi is None:
            raise RuntimeError("PBRSMS.step called before reset(phi0)")
        if self._done:
            raise RuntimeError("PBRSMS.step called after a terminal step; call reset(phi0) to start an episode")
        phi_next = _check_finite("phi_next", phi_next)
        env_reward = _check_finite("env_reward", env_reward)
        gamma = self.config.gamma
        m_t = self._milestone
        m_next = max(m_t, bisect.bisect_right(self._thresholds, phi_next))
        # Into the absorbing state: its Φ̃_T, split into φ and Ψ parts (module docstring); else into s_{t+1}.
        phi_to, psi_to = self._terminal if terminal else (phi_next, self._psi[m_next])
        local = gamma * phi_to - self._phi
        global_ = gamma * psi_to - self._psi[m_t]
        self._phi = phi_next
        self._milestone = m_next
        self._done = bool(terminal)
        return ShapedStep(
            reward=env_reward + local + global_,
            local=local,
            global_=global_,
            milestone=m_next,
            potential=phi_next,
            env_reward=env_reward,
            new_milestones=m_next - m_t,
        )


def shape_trajectory(
    shaper_or_config: PBRSMS | PBRSMSConfig,
    potentials: Sequence[float] | np.ndarray,
    env_rewards: Sequence[float] | np.ndarray | None = None,
    terminal_last: bool = False,
) -> dict[str, np.ndarray]:
    """Shape a recorded episode with the same :meth:`PBRSMS.step` loop the online node uses.

    ``potentials[0]`` is φ(s_0) and ``potentials[t+1]`` is φ(s_{t+1}); ``env_rewards[t]`` is R_t
    (zeros when None). ``terminal_last`` marks the last transition terminal (absorbing); leave it
    False for a truncated episode. A given shaper's own episode state is not touched: a fresh one is
    built from its config. Returns arrays of length ``len(potentials) - 1``: ``reward``, ``local``,
    ``global_`` (float64) and ``milestone`` (int64, m_{t+1}).
    """
    config = shaper_or_config.config if isinstance(shaper_or_config, PBRSMS) else shaper_or_config
    if not isinstance(config, PBRSMSConfig):
        raise ValueError(f"shape_trajectory needs a PBRSMS or PBRSMSConfig, got {type(shaper_or_config).__name__}")
    phis = np.asarray(potentials, dtype=np.float64)
    if phis.ndim != 1 or phis.size < 1:
        raise ValueError(f"potentials must be a 1-D sequence with at least φ(s_0), got shape {phis.shape}")
    n = phis.size - 1
    if env_rewards is None:
        rewards = np.zeros(n)
    else:
        rewards = np.asarray(env_rewards, dtype=np.float64)
        if rewards.shape != (n,):
            raise ValueError(f"env_rewards must have len(potentials) - 1 = {n} values, got shape {rewards.shape}")
    shaper = PBRSMS.from_config(config)
    shaper.reset(float(phis[0]))
    out = {
        "reward": np.empty(n),
        "local": np.empty(n),
        "global_": np.empty(n),
        "milestone": np.empty(n, dtype=np.int64),
    }
    for t in range(n):
        st = shaper.step(float(phis[t + 1]), float(rewards[t]), terminal=terminal_last and t == n - 1)
        out["reward"][t] = st.reward
        out["local"][t] = st.local
        out["global_"][t] = st.global_
        out["milestone"][t] = st.milestone
    return out
