"""Builders for the RLPD tests: a tiny point-mass task, small configs, weight copying between critic layouts.

Imported as ``from rl_helpers import ...`` (pytest puts this directory on sys.path).
"""

from __future__ import annotations

import numpy as np
import torch

from flora.rl.config import RLPDConfig
from flora.rl.networks import EnsembleCritic


class PointMass:
    """A 2-D point that must reach a fixed goal (gymnasium-style API, actions in [-1, 1]²).

    obs = position (2,); action = velocity command, position += 0.1·action (clipped to the [-1, 1]² box);
    reward = −‖position − goal‖; terminated when within 0.1 of the goal; truncated after ``horizon`` steps.
    A random policy wanders (return ≈ −horizon · mean distance); a good one arrives in ~10 steps.
    """

    goal = np.array([0.5, -0.5], np.float32)

    def __init__(self, horizon: int = 30) -> None:
        self.horizon = horizon
        self.pos = np.zeros(2, np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict]:
        self.pos = np.random.default_rng(seed).uniform(-1.0, 1.0, 2).astype(np.float32)
        self.t = 0
        return self.pos.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.clip(np.asarray(action, np.float32).reshape(2), -1.0, 1.0)
        self.pos = np.clip(self.pos + 0.1 * a, -1.0, 1.0).astype(np.float32)
        self.t += 1
        dist = float(np.linalg.norm(self.pos - self.goal))
        terminated = dist < 0.1
        truncated = not terminated and self.t >= self.horizon
        return self.pos.copy(), -dist, terminated, truncated, {}

    def expert(self, obs: np.ndarray) -> np.ndarray:
        """Straight to the goal at full speed (the scripted demonstrator)."""
        return np.clip((self.goal - obs) / 0.1, -1.0, 1.0).astype(np.float32)


def small_config(**overrides: object) -> RLPDConfig:
    """A config small enough for unit tests (CPU, 1 thread, tiny networks)."""
    values: dict = {
        "hidden_dims": (32, 32),
        "num_critics": 4,
        "critic_subset": 2,
        "utd_ratio": 2,
        "batch_size": 16,
        "learning_starts": 16,
        "replay_capacity": 1000,
        "device": "cpu",
        "num_threads": 1,
    }
    values.update(overrides)
    return RLPDConfig(**values)


def member_weights(critic: EnsembleCritic, e: int) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]]:
    """Per layer of member ``e``: (weight (in, out), bias (out,), LayerNorm (scale, shift) or None)."""
    g, i = critic.locate(e)
    group = critic.groups[g]
    layers = []
    for k, lin in enumerate(group.hidden):
        norm = None if group.norms is None else (group.norms[k].weight[i, 0], group.norms[k].bias[i, 0])
        layers.append((lin.weight[i], lin.bias[i, 0], norm))
    layers.append((group.head.weight[i], group.head.bias[i, 0], None))
    return layers


@torch.no_grad()
def copy_members(src: EnsembleCritic, dst: EnsembleCritic) -> None:
    """Give ``dst`` the member weights of ``src`` whatever the grouping of each."""
    for e in range(src.num_members):
        for (w, b, n), (w2, b2, n2) in zip(member_weights(src, e), member_weights(dst, e), strict=True):
            w2.copy_(w)
            b2.copy_(b)
            if n is not None:
                n2[0].copy_(n[0])
                n2[1].copy_(n[1])
