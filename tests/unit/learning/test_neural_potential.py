"""The neural-potential ablation: features, the relaxed objective, that training happens, causality, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flora.learning.neural_potential import NeuralPotential, NeuralPotentialConfig, flow_features, relaxed_losses
from tests.builders import moved, pick_and_lift

ROIS = ("gripper", "object", "target")


def demos() -> tuple[list, list]:
    flows = [pick_and_lift(steps=s, lift=lift) for s, lift in [(24, 0.2), (28, 0.25), (20, 0.15)]]
    labels = [(np.arange(len(f)) >= len(f) // 2).astype(np.int64) for f in flows]
    return flows, labels


def test_features_are_centroids_and_displacements_in_roi_order() -> None:
    flows = pick_and_lift(steps=10, lift=0.2)
    x = flow_features(flows, ROIS)
    assert x.shape == (10, 18)  # per RoI: centroid (3), displacement from frame 0 (3)
    per_roi = x.reshape(10, 3, 6)
    np.testing.assert_allclose(per_roi[0, :, 3:], 0.0)  # no displacement at t = 0
    np.testing.assert_allclose(per_roi[-1, 1, 5], 0.2, atol=1e-9)  # the object rose by `lift`
    np.testing.assert_allclose(per_roi[:, 2, :3], np.repeat(per_roi[:1, 2, :3], 10, axis=0))  # target still


def test_relaxed_terms_reward_what_j_rewards() -> None:
    config = NeuralPotentialConfig()
    labels = torch.tensor([[0, 0, 1, 1]])
    valid = torch.ones(1, 4, dtype=torch.bool)
    good_logits = torch.tensor([[[5.0, 0.0], [5.0, 0.0], [0.0, 5.0], [0.0, 5.0]]])
    rising = relaxed_losses(torch.tensor([[0.1, 0.4, 0.6, 0.9]]), good_logits, labels, valid, config)
    falling = relaxed_losses(torch.tensor([[0.9, 0.6, 0.4, 0.1]]), -good_logits, labels, valid, config)
    for term in ("stage", "prog", "pbrs"):
        assert rising[term] < falling[term], term
    assert rising["pbrs"] == 0.0  # every step clears γp_{t+1} − p_t >= m


def test_training_lowers_the_loss_and_raises_the_exact_j() -> None:
    flows, labels = demos()
    config = NeuralPotentialConfig(steps=60, seed=3)
    untrained = NeuralPotential(ROIS, 2, config).score(flows, labels)
    model = NeuralPotential(ROIS, 2, config).fit(flows, labels)
    trained = model.score(flows, labels)
    assert len(model.history) == 60
    assert model.history[-1]["loss"] < 0.5 * model.history[0]["loss"]
    assert trained.mean > untrained.mean + 0.5 and trained.mean_stage > 0.9 and trained.mean_prog > 0.9
    p, stages = model.predict(flows[0])
    assert p.shape == stages.shape == (24,) and np.all((p > 0) & (p < 1)) and stages.dtype == np.int64


def test_the_potential_at_t_never_looks_ahead() -> None:
    flows, labels = demos()
    model = NeuralPotential(ROIS, 2, NeuralPotentialConfig(steps=5)).fit(flows, labels)
    changed = flows[0][:12] + [moved(f, "object", (0.3, -0.2, 0.5)) for f in flows[0][12:]]
    before, after = model.predict(flows[0])[0], model.predict(changed)[0]
    np.testing.assert_allclose(before[:12], after[:12], rtol=1e-5, atol=1e-6)
    assert not np.allclose(before[12:], after[12:])


def test_same_seed_same_model_and_the_callers_rng_and_threads_are_untouched() -> None:
    flows, labels = demos()
    torch.manual_seed(123)
    expected_draw = torch.rand(1)
    torch.manual_seed(123)
    threads = torch.get_num_threads()
    runs = [NeuralPotential(ROIS, 2, NeuralPotentialConfig(steps=10, seed=5, threads=1)).fit(flows, labels)
            for _ in range(2)]
    assert torch.rand(1) == expected_draw and torch.get_num_threads() == threads
    np.testing.assert_array_equal(runs[0].predict(flows[1])[0], runs[1].predict(flows[1])[0])


def test_mismatched_inputs_are_refused() -> None:
    flows, labels = demos()
    with pytest.raises(ValueError, match="label sequences"):
        NeuralPotential(ROIS, 2).fit(flows, labels[:2])
    with pytest.raises(ValueError, match="frames"):
        NeuralPotential(ROIS, 2).fit(flows, [labels[0][:-1], labels[1], labels[2]])
    with pytest.raises(ValueError, match="multiple of heads"):
        NeuralPotentialConfig(width=30, heads=4)
