"""Observation standardisation: fixed from the demo buffer, applied where observations enter the networks, saved."""

from __future__ import annotations

import numpy as np
import pytest
from rl_helpers import small_config

from flora.rl.demos import DemoEpisode, demo_buffer
from flora.rl.learner import RLPDLearner
from flora.rl.rlpd import RLPDAgent


def _demos(seed: int = 0) -> list[DemoEpisode]:
    rng = np.random.default_rng(seed)
    # centimetre-scale features around 0.5 m, and one that never moves (like box_open's orientation)
    out = []
    for _ in range(3):
        obs = np.concatenate([0.5 + 0.02 * rng.standard_normal((11, 2)), np.full((11, 1), 0.7)], axis=1)
        out.append(DemoEpisode(obs, rng.uniform(-1, 1, (10, 2)), rng.standard_normal(10), terminated=True))
    return out


def test_the_demo_buffer_fixes_the_standardisation_with_a_floor() -> None:
    demos = _demos()
    learner = RLPDLearner(3, 2, small_config(obs_norm_min_std=0.01), demo_buffer=demo_buffer(demos))
    obs = np.concatenate([d.observations[:-1] for d in demos])
    np.testing.assert_allclose(learner.agent.obs_loc.numpy(), obs.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(learner.agent.obs_scale.numpy(), np.maximum(obs.std(axis=0), 0.01), rtol=1e-5)
    assert learner.agent.obs_scale[2] == pytest.approx(0.01)  # the constant feature: the floor, not 0
    plain = RLPDLearner(3, 2, small_config(obs_norm=False), demo_buffer=demo_buffer(demos))
    assert np.all(plain.agent.obs_loc.numpy() == 0.0) and np.all(plain.agent.obs_scale.numpy() == 1.0)


def test_acting_on_raw_observations_equals_acting_on_standardised_ones_without() -> None:
    loc, scale = np.array([0.5, -0.2, 0.7], np.float32), np.array([0.02, 0.05, 0.01], np.float32)
    normed, plain = RLPDAgent(3, 2, small_config()), RLPDAgent(3, 2, small_config())  # same seed: same weights
    normed.set_observation_normalisation(loc, scale)
    raw = loc + scale * np.random.default_rng(1).standard_normal((5, 3)).astype(np.float32)
    np.testing.assert_allclose(normed.act(raw, deterministic=True), plain.act((raw - loc) / scale, deterministic=True),
                               atol=1e-5)
    restored = RLPDAgent(3, 2, small_config())
    restored.load_state_dict(normed.state_dict())
    np.testing.assert_array_equal(restored.act(raw, deterministic=True), normed.act(raw, deterministic=True))
    with pytest.raises(ValueError, match="positive scale"):
        normed.set_observation_normalisation(loc, np.zeros(3))


def test_standardise_shows_what_the_networks_see() -> None:
    agent = RLPDAgent(3, 2, small_config())
    raw = np.array([[0.54, -0.2, 0.7]], np.float32)
    np.testing.assert_array_equal(agent.standardise(raw), raw)  # identity until set
    agent.set_observation_normalisation(np.array([0.5, -0.2, 0.7]), np.array([0.02, 0.05, 0.01]))
    np.testing.assert_allclose(agent.standardise(raw), [[2.0, 0.0, 0.0]], atol=1e-5)
