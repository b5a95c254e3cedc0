"""Replay ring buffer, symmetric demo/online sampling, the demo buffer and the observation features."""

from __future__ import annotations

import numpy as np
import pytest

from flora.flow.motion_flow import MotionFlow
from flora.potential.primitives import centroid
from flora.rl.demos import DemoEpisode, demo_buffer
from flora.rl.observation import FEATURES_PER_ROI, build_observation, flow_features
from flora.rl.replay import TRANSITION_KEYS, ReplayBuffer, sample_mixed
from flora.shaping import PBRSMSConfig, shape_trajectory
from tests.builders import make_flow, moved, occluded


def _fill(buffer: ReplayBuffer, rewards: np.ndarray) -> None:
    n = len(rewards)
    obs = np.repeat(rewards[:, None], buffer.obs_dim, axis=1)
    buffer.add_batch(obs, np.zeros((n, buffer.act_dim)), rewards, obs + 1, np.zeros(n, bool), np.zeros(n, bool))


def test_ring_buffer_overwrites_oldest_and_round_trips(tmp_path) -> None:
    buf = ReplayBuffer(5, 2, 1)
    _fill(buf, np.arange(3, dtype=np.float32))
    buf.add(np.full(2, 3.0), np.zeros(1), 3.0, np.full(2, 4.0), terminated=True, truncated=False)
    _fill(buf, np.arange(4, 7, dtype=np.float32))  # wraps: 0 and 1 are overwritten
    assert len(buf) == 5
    assert sorted(buf.state_dict()["reward"].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    batch = buf.sample(100, np.random.default_rng(0))
    assert set(batch) == set(TRANSITION_KEYS)
    assert batch["obs"].shape == (100, 2) and batch["reward"].shape == (100,) and batch["terminated"].dtype == bool
    np.testing.assert_array_equal(batch["obs"][:, 0], batch["reward"])  # rows stay together
    assert batch["terminated"][batch["reward"] == 3.0].all() and not batch["terminated"][batch["reward"] != 3.0].any()

    buf.save(tmp_path / "b.npz")
    again = ReplayBuffer.load(tmp_path / "b.npz")
    for key in TRANSITION_KEYS:
        np.testing.assert_array_equal(again.state_dict()[key], buf.state_dict()[key])
    _fill(again, np.array([7.0], np.float32))
    _fill(buf, np.array([7.0], np.float32))
    np.testing.assert_array_equal(again.state_dict()["reward"], buf.state_dict()["reward"])  # same ring position

    big = ReplayBuffer(3, 2, 1)
    _fill(big, np.arange(10, dtype=np.float32))
    assert sorted(big.state_dict()["reward"].tolist()) == [7.0, 8.0, 9.0]


def test_buffer_rejects_bad_shapes_and_non_finite_values() -> None:
    buf = ReplayBuffer(4, 2, 1)
    with pytest.raises(ValueError, match="obs has shape"):
        buf.add(np.zeros(3), np.zeros(1), 0.0, np.zeros(2), False)
    with pytest.raises(ValueError, match="reward is not finite"):
        buf.add(np.zeros(2), np.zeros(1), float("nan"), np.zeros(2), False)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="capacity/obs_dim/act_dim"):
        ReplayBuffer(5, 2, 1).load_state_dict(buf.state_dict())


def test_every_minibatch_is_half_demo_half_online() -> None:
    online, demo = ReplayBuffer(50, 1, 1), ReplayBuffer(50, 1, 1)
    _fill(online, np.full(20, 1.0, np.float32))
    _fill(demo, np.full(20, -1.0, np.float32))
    rng = np.random.default_rng(0)
    batch = sample_mixed(online, demo, num_minibatches=4, batch_size=10, demo_fraction=0.5, rng=rng)
    assert batch["reward"].shape == (40,)
    for i in range(4):  # not just the whole batch: each UTD minibatch is mixed (RLPD's interleave)
        block = batch["reward"][i * 10 : (i + 1) * 10]
        assert (block < 0).sum() == 5 and (block > 0).sum() == 5
    third = sample_mixed(online, demo, 1, 9, 1 / 3, rng)
    assert (third["reward"] < 0).sum() == 3


def test_mixed_sampling_falls_back_to_the_non_empty_buffer() -> None:
    online, demo, empty = ReplayBuffer(10, 1, 1), ReplayBuffer(10, 1, 1), ReplayBuffer(10, 1, 1)
    _fill(online, np.ones(5, np.float32))
    _fill(demo, -np.ones(5, np.float32))
    rng = np.random.default_rng(0)
    assert (sample_mixed(online, None, 2, 8, 0.5, rng)["reward"] > 0).all()
    assert (sample_mixed(online, empty, 2, 8, 0.5, rng)["reward"] > 0).all()
    assert (sample_mixed(empty, demo, 2, 8, 0.5, rng)["reward"] < 0).all()
    with pytest.raises(ValueError, match="both"):
        sample_mixed(empty, None, 1, 4, 0.5, rng)


def test_demo_buffer_marks_the_end_of_each_episode() -> None:
    obs = np.arange(8, dtype=np.float32).reshape(4, 2)
    success = DemoEpisode(obs, np.zeros((3, 1)), np.array([0.1, 0.2, 0.3]), terminated=True)
    cut = DemoEpisode(obs[:3], np.ones((2, 1)), np.array([0.4, 0.5]), terminated=False)
    buf = demo_buffer([success, cut])
    state = buf.state_dict()
    assert len(buf) == 5
    np.testing.assert_array_equal(state["terminated"], [False, False, True, False, False])
    np.testing.assert_array_equal(state["truncated"], [False, False, False, False, True])
    np.testing.assert_array_equal(state["next_obs"][0], obs[1])
    with pytest.raises(ValueError, match="normalised"):
        DemoEpisode(obs, np.full((3, 1), 2.0), np.zeros(3), terminated=True)
    with pytest.raises(ValueError, match="T \\+ 1"):
        DemoEpisode(obs, np.zeros((4, 1)), np.zeros(4), terminated=True)


def test_demo_relabelling_uses_the_pbrs_ms_shaping() -> None:
    shaping = PBRSMSConfig(gamma=0.9, num_milestones=2, phi_max=1.0, bonuses=1.0)
    potentials = np.array([0.0, 0.3, 0.6, 1.0])
    obs = np.zeros((4, 2), np.float32)
    episode = DemoEpisode.relabelled(obs, np.zeros((3, 1)), potentials, shaping, terminated=True)
    expected = shape_trajectory(shaping, potentials, terminal_last=True)["reward"]
    np.testing.assert_allclose(episode.rewards, expected.astype(np.float32))
    # milestone 1 (φ ≥ 0.5) is unlocked on step 2: local 0.9·0.6 − 0.3 plus global 0.9·1 − 0
    assert episode.rewards[1] == pytest.approx(0.9 * 0.6 - 0.3 + 0.9)


def test_flow_features_centroid_motion_and_occlusion() -> None:
    first = make_flow({"lid": (0.0, 0.0, 0.1), "box": (0.2, 0.0, 0.0)})
    now = moved(first, "lid", (0.0, 0.0, 0.05))
    feats = flow_features(now, ["lid", "box"], first).reshape(2, FEATURES_PER_ROI)
    np.testing.assert_allclose(feats[0, 3:6], [0.0, 0.0, 0.05], atol=1e-6)
    np.testing.assert_allclose(feats[1, 3:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(feats[0, :3], centroid(now, "lid"), atol=1e-6)  # the reward's position
    assert feats[0, 6] == 1.0
    carried = MotionFlow(now.names, now.counts, now.points, now.visible, centres=np.array([[0.5, 0.5, 0.5], [1, 1, 1]]))
    np.testing.assert_allclose(flow_features(carried, ["lid"], first)[:3], [0.5, 0.5, 0.5])

    hidden = flow_features(occluded(now, "lid"), ["lid", "box"], first).reshape(2, FEATURES_PER_ROI)
    np.testing.assert_array_equal(hidden[0], 0.0)  # no centroid: zeros and visible fraction 0, never NaN
    np.testing.assert_allclose(hidden[1], feats[1])

    obs = build_observation(np.array([0.1, 0.2, 0.3, 1.0]), now, ["box", "lid"], first)
    assert obs.shape == (4 + 2 * FEATURES_PER_ROI,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[4 : 4 + FEATURES_PER_ROI], feats[1])  # RoIs in the order asked for
    with pytest.raises(ValueError, match="no RoI 'peg'"):
        flow_features(now, ["peg"])
