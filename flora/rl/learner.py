"""The RLPD learner a training loop drives: act → observe → train_step, with both buffers and the RNG.

:class:`RLPDLearner` is what the ROS learner node wraps and what a lockstep run or a test calls
directly; it owns everything a checkpoint must restore (agent, online and demo buffers, the numpy
generator of the replay sampling, the step counter). :func:`run_lockstep` is the lockstep loop:
one environment step, then the step's UTD updates, then the next step — compute, not the robot,
bounds it, and the environment simply waits.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from flora.rl.config import RLPDConfig, apply_threads
from flora.rl.replay import ReplayBuffer, sample_mixed
from flora.rl.rlpd import RLPDAgent

__all__ = ["Env", "RLPDLearner", "run_lockstep"]


class RLPDLearner:
    """Agent + online buffer + optional demo buffer + sampling RNG + counters, for one run.

    ``demo_buffer`` holds the demonstrations relabelled with the learned reward (see
    :func:`flora.rl.demos.demo_buffer`); it is sampled for ``config.demo_fraction`` of every
    minibatch, and with ``config.obs_norm`` its observations fix the agent's observation standardisation.
    Thread counts are applied on construction (explicitly; see ``RLPDConfig.num_threads``).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, config: RLPDConfig | None = None, demo_buffer: ReplayBuffer | None = None
    ) -> None:
        self.config = config or RLPDConfig()
        apply_threads(self.config.num_threads, self.config.num_interop_threads)
        if demo_buffer is not None and (demo_buffer.obs_dim, demo_buffer.act_dim) != (obs_dim, act_dim):
            raise ValueError(
                f"demo buffer has obs_dim/act_dim {(demo_buffer.obs_dim, demo_buffer.act_dim)}, "
                f"the learner {(obs_dim, act_dim)}"
            )
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.agent = RLPDAgent(obs_dim, act_dim, self.config)
        self.online = ReplayBuffer(self.config.replay_capacity, obs_dim, act_dim)
        self.demo = demo_buffer
        if self.config.obs_norm and demo_buffer is not None and len(demo_buffer) > 0:
            demo_obs = demo_buffer.gather(np.arange(len(demo_buffer)))["obs"]
            self.agent.set_observation_normalisation(
                demo_obs.mean(axis=0), np.maximum(demo_obs.std(axis=0), self.config.obs_norm_min_std))
        self.rng = np.random.default_rng(self.config.seed + 3)
        self.env_steps = 0
        self.last_metrics: dict[str, float] = {}

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """The action for ``obs``: uniform in [-1, 1] during the first ``random_steps`` (unless deterministic)."""
        if not deterministic and self.env_steps < self.config.random_steps:
            return self.rng.uniform(-1.0, 1.0, size=self.act_dim).astype(np.float32)
        return self.agent.act(obs, deterministic=deterministic)

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool = False,
    ) -> None:
        """Record one online transition (``terminated`` vs ``truncated``: see flora.rl.replay)."""
        self.online.add(obs, action, reward, next_obs, terminated, truncated)
        self.env_steps += 1

    @property
    def ready(self) -> bool:
        """Whether :meth:`train_step` updates: ``learning_starts`` online transitions have been observed."""
        return len(self.online) >= max(1, self.config.learning_starts)

    def train_step(self) -> dict[str, float] | None:
        """One learner step: ``utd_ratio`` critic updates and one actor update on a mixed batch; None if not ready."""
        if not self.ready:
            return None
        cfg = self.config
        batch = sample_mixed(self.online, self.demo, cfg.utd_ratio, cfg.batch_size, cfg.demo_fraction, self.rng)
        self.last_metrics = self.agent.update(batch)
        return self.last_metrics

    def state_dict(self) -> dict[str, Any]:
        """Agent state plus the learner's own (RNG, counters); the buffers are saved apart (checkpoint.py)."""
        return {"agent": self.agent.state_dict(), "rng": self.rng.bit_generator.state, "env_steps": self.env_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (buffers are restored apart)."""
        self.agent.load_state_dict(state["agent"])
        self.rng.bit_generator.state = state["rng"]
        self.env_steps = int(state["env_steps"])


class Env(Protocol):
    """The gymnasium-style interface :func:`run_lockstep` needs (actions in [-1, 1])."""

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict]: ...

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]: ...


def run_lockstep(env: Env, learner: RLPDLearner, num_steps: int, seed: int = 0) -> list[float]:
    """Run ``num_steps`` environment steps, taking the learner step (its UTD updates) after every one.

    Episodes end on ``terminated`` or ``truncated`` and restart with seeds ``seed, seed + 1, …``.
    Returns the undiscounted return of every episode that finished.
    """
    returns: list[float] = []
    episode = 0
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(num_steps):
        action = learner.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        learner.observe(obs, action, reward, next_obs, terminated, truncated)
        learner.train_step()
        total += float(reward)
        obs = next_obs
        if terminated or truncated:
            returns.append(total)
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
            total = 0.0
    return returns
