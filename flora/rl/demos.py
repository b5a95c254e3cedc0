"""The demo buffer: demonstration episodes relabelled with the learned reward.

RLPD samples half of every minibatch from offline data. In FLORA that data is the demonstration
bags, whose transitions carry no reward of their own: each episode's observations are built with
the same :func:`flora.rl.observation.build_observation` the online loop uses, its potentials φ come
from the learned reward program, and its rewards from :func:`flora.shaping.shape_trajectory` — the
same PBRS-MS loop the reward node runs online, so demo and online rewards can never disagree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flora.rl.replay import ReplayBuffer
from flora.shaping import PBRSMSConfig, shape_trajectory

__all__ = ["DemoEpisode", "demo_buffer"]


@dataclass(frozen=True)
class DemoEpisode:
    """One demonstration: T transitions of an episode, with rewards already relabelled."""

    observations: np.ndarray
    """(T + 1, obs_dim): o_0 … o_T (proprioception + flow features, never simulator state)."""
    actions: np.ndarray
    """(T, act_dim) in [-1, 1]: the normalised commands the bridge would have received."""
    rewards: np.ndarray
    """(T,): the learned (shaped) reward R'_t of each transition."""
    terminated: bool
    """Whether the last transition ended the task (success); otherwise the demo was cut and bootstraps."""

    def __post_init__(self) -> None:
        obs = np.asarray(self.observations, np.float32)
        actions = np.asarray(self.actions, np.float32)
        rewards = np.asarray(self.rewards, np.float32).reshape(-1)
        t = len(rewards)
        if obs.ndim != 2 or len(obs) != t + 1:
            raise ValueError(f"DemoEpisode: observations must be (T + 1, obs_dim) with T = {t}, got {obs.shape}")
        if actions.ndim != 2 or len(actions) != t:
            raise ValueError(f"DemoEpisode: actions must be (T, act_dim) with T = {t}, got {actions.shape}")
        if t == 0:
            raise ValueError("DemoEpisode: an episode needs at least one transition")
        if np.any(np.abs(actions) > 1.0 + 1e-6):
            raise ValueError("DemoEpisode: actions must be normalised to [-1, 1] (the policy's range)")
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", np.clip(actions, -1.0, 1.0))
        object.__setattr__(self, "rewards", rewards)
        object.__setattr__(self, "terminated", bool(self.terminated))

    @classmethod
    def relabelled(
        cls,
        observations: np.ndarray,
        actions: np.ndarray,
        potentials: Sequence[float] | np.ndarray,
        shaping: PBRSMSConfig,
        terminated: bool,
        env_rewards: Sequence[float] | np.ndarray | None = None,
    ) -> DemoEpisode:
        """An episode whose rewards are the PBRS-MS shaped rewards of the learned potentials.

        ``potentials[t]`` is φ(o_t) for t = 0 … T (the learned program on the demo's flow);
        ``env_rewards`` the sparse R_t (zeros when None). The shaping is
        :func:`flora.shaping.shape_trajectory`, with the last step absorbing when ``terminated``.
        """
        shaped = shape_trajectory(shaping, potentials, env_rewards, terminal_last=terminated)
        return cls(observations, actions, shaped["reward"], terminated)


def demo_buffer(episodes: Sequence[DemoEpisode], capacity: int | None = None) -> ReplayBuffer:
    """A replay buffer holding every transition of ``episodes`` (capacity: exactly that many by default).

    Only the last transition of an episode can be terminal, and only when ``episode.terminated``;
    the last transition of a cut demo is marked truncated (it bootstraps).
    """
    if not episodes:
        raise ValueError("demo_buffer needs at least one episode")
    obs_dim = episodes[0].observations.shape[1]
    act_dim = episodes[0].actions.shape[1]
    total = sum(len(e.rewards) for e in episodes)
    buffer = ReplayBuffer(capacity or total, obs_dim, act_dim)
    for i, ep in enumerate(episodes):
        if ep.observations.shape[1] != obs_dim or ep.actions.shape[1] != act_dim:
            raise ValueError(
                f"demo episode {i} has obs/act dims {ep.observations.shape[1]}/{ep.actions.shape[1]}, "
                f"episode 0 has {obs_dim}/{act_dim}"
            )
        t = len(ep.rewards)
        terminated = np.zeros(t, bool)
        truncated = np.zeros(t, bool)
        (terminated if ep.terminated else truncated)[-1] = True
        buffer.add_batch(ep.observations[:-1], ep.actions, ep.rewards, ep.observations[1:], terminated, truncated)
    return buffer
