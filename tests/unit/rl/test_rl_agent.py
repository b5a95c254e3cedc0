"""RLPDAgent: TD target (terminal vs truncation), Polyak math, grouping exactness, counters, state invariants."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rl_helpers import copy_members, small_config

from flora.rl.config import RLPDConfig
from flora.rl.rlpd import RLPDAgent, polyak_update, td_target


def _batch(n: int, obs_dim: int = 3, act_dim: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "next_obs": rng.standard_normal((n, obs_dim)).astype(np.float32),
        "terminated": rng.random(n) < 0.2,
        "truncated": rng.random(n) < 0.2,
    }


def _tensors(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in batch.items()}


def test_td_target_cuts_bootstrap_on_termination_only() -> None:
    reward = torch.tensor([1.0, 2.0, 3.0, 4.0])
    terminated = torch.tensor([0.0, 1.0, 0.0, 0.0])  # row 2 is a time-limit truncation: not terminal here
    next_q = torch.tensor([10.0, 20.0, 30.0, 40.0])
    torch.testing.assert_close(td_target(reward, terminated, next_q, 0.5), torch.tensor([6.0, 2.0, 18.0, 24.0]))
    log_prob = torch.tensor([-1.0, -1.0, 2.0, 0.0])
    with_entropy = td_target(reward, terminated, next_q, 0.5, log_prob, temperature=0.1)
    torch.testing.assert_close(with_entropy, torch.tensor([6.05, 2.0, 17.9, 24.0]))


def _constant_q(obs: torch.Tensor, action: torch.Tensor, members: list[int] | None = None) -> torch.Tensor:
    """Stands in for the target ensemble's forward: Q'(s', a') = 5 for every member asked for."""
    return torch.full((len(members), obs.shape[0]), 5.0)


@pytest.mark.parametrize("backup_entropy", [False, True])
def test_agent_target_uses_terminated_not_truncated(backup_entropy: bool) -> None:
    agent = RLPDAgent(3, 2, small_config(batch_size=4, backup_entropy=backup_entropy, gamma=0.9))
    agent.target_critic.forward = _constant_q  # the target's parameters stay, for the Polyak step
    batch = _batch(4)
    batch["reward"] = np.array([1.0, 1.0, 1.0, 1.0], np.float32)
    batch["terminated"] = np.array([True, False, False, False])
    batch["truncated"] = np.array([False, True, False, False])
    gen_state = agent.generator.get_state()
    info = agent.update_critic(_tensors(batch))
    expected = np.array([1.0, 1.0 + 0.9 * 5.0, 1.0 + 0.9 * 5.0, 1.0 + 0.9 * 5.0])
    if backup_entropy:  # the same next-action draw, replayed from the generator state
        agent.generator.set_state(gen_state)
        _, log_prob = agent.actor(torch.as_tensor(batch["next_obs"]), generator=agent.generator)
        mask = np.array([0.0, 1.0, 1.0, 1.0])
        expected = expected - 0.9 * mask * agent.config.init_temperature * log_prob.detach().numpy()
    assert info["target_q"] == pytest.approx(expected.mean(), rel=1e-5)


def test_polyak_math_after_a_critic_update() -> None:
    agent = RLPDAgent(3, 2, small_config(batch_size=8, tau=0.1))
    with torch.no_grad():  # make target and online differ before the update
        for p in agent.target_critic.parameters():
            p.add_(torch.randn_like(p))
    before = [p.detach().clone() for p in agent.target_critic.parameters()]
    agent.update_critic(_tensors(_batch(8)))
    for t_before, t_after, online in zip(
        before, agent.target_critic.parameters(), agent.critic.parameters(), strict=True
    ):
        torch.testing.assert_close(t_after, 0.9 * t_before + 0.1 * online.detach())
    a, b = [torch.zeros(3)], [torch.ones(3)]
    polyak_update(a, b, 0.25)
    torch.testing.assert_close(a[0], torch.full((3,), 0.25))


def test_update_counts_utd_critic_steps_and_one_actor_step() -> None:
    agent = RLPDAgent(3, 2, small_config(utd_ratio=3, batch_size=8))
    info = agent.update(_batch(24))
    assert (agent.num_critic_updates, agent.num_actor_updates) == (3, 1)
    for key in ("critic_loss", "q_mean", "target_q", "actor_loss", "entropy", "temperature", "temperature_loss"):
        assert np.isfinite(info[key]), key
    with pytest.raises(ValueError, match=r"obs has shape \(16, 3\), expected \(24, 3\)"):
        agent.update(_batch(16))
    bad = _batch(24)
    bad["reward"] = bad["reward"][:, None]
    with pytest.raises(ValueError, match="reward"):
        agent.update(bad)


def test_actor_update_leaves_critics_untouched() -> None:
    agent = RLPDAgent(3, 2, small_config(batch_size=8))
    agent.update_critic(_tensors(_batch(8)))
    params = [p.detach().clone() for p in agent.critic.parameters()]
    grads = [p.grad.clone() for p in agent.critic.parameters()]
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    agent.update_actor_and_temperature(torch.as_tensor(_batch(8)["obs"]))
    for p, before, grad in zip(agent.critic.parameters(), params, grads, strict=True):
        assert torch.equal(p, before) and torch.equal(p.grad, grad) and p.requires_grad
    assert any(not torch.equal(p, b) for p, b in zip(agent.actor.parameters(), actor_before, strict=True))


@pytest.mark.parametrize("group_size", [1, 3])
def test_grouped_update_equals_one_batched_update(group_size: int) -> None:
    """Forward/backward group by group gives the gradients of the whole ensemble loss."""
    batched = RLPDAgent(3, 2, small_config(num_critics=5, critic_group_size=5, batch_size=8))
    grouped = RLPDAgent(3, 2, small_config(num_critics=5, critic_group_size=group_size, batch_size=8))
    copy_members(batched.critic, grouped.critic)
    copy_members(batched.target_critic, grouped.target_critic)
    grouped.actor.load_state_dict(batched.actor.state_dict())
    batch = _batch(16)
    info_b = batched.update(batch)
    info_g = grouped.update(batch)
    for key, value in info_b.items():
        assert info_g[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key
    obs = torch.randn(6, 3)
    action = torch.rand(6, 2)
    torch.testing.assert_close(batched.critic(obs, action), grouped.critic(obs, action), rtol=1e-5, atol=1e-6)
    for pa, pb in zip(batched.actor.parameters(), grouped.actor.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)


def test_temperature_moves_towards_the_entropy_target() -> None:
    # a target entropy far above what the policy has: α must grow; far below: α must shrink
    for target, grows in ((50.0, True), (-50.0, False)):
        agent = RLPDAgent(3, 2, small_config(target_entropy=target, temperature_lr=1e-2))
        for _ in range(5):
            agent.update_actor_and_temperature(torch.randn(16, 3))
        assert (agent.temperature > agent.config.init_temperature) == grows


def test_act_shapes_range_and_default_target_entropy() -> None:
    agent = RLPDAgent(3, 2, small_config())
    single = agent.act(np.zeros(3))
    many = agent.act(np.random.default_rng(0).standard_normal((7, 3)) * 100)
    assert single.shape == (2,) and many.shape == (7, 2) and single.dtype == np.float32
    assert np.all(np.abs(many) <= 1.0)
    np.testing.assert_array_equal(agent.act(np.ones(3), deterministic=True), agent.act(np.ones(3), deterministic=True))
    with pytest.raises(ValueError, match="obs must be"):
        agent.act(np.zeros(4))
    assert agent.target_entropy == -1.0  # −act_dim/2, RLPD's


def test_optimisers_step_the_modules_parameters_after_load_state_dict() -> None:
    """Invariant (as LeRobot pins it): loading state never detaches an optimiser from the module's tensors."""
    source = RLPDAgent(3, 2, small_config(batch_size=8))
    source.update(_batch(16))
    agent = RLPDAgent(3, 2, small_config(batch_size=8, seed=7))
    ids_before = {name: [id(p) for g in opt.param_groups for p in g["params"]] for name, opt in _optimisers(agent)}
    agent.load_state_dict(source.state_dict())
    pairs = {
        "actor": list(agent.actor.parameters()),
        "critic": list(agent.critic.parameters()),
        "temperature": [agent.log_temperature],
    }
    for name, opt in _optimisers(agent):
        params = [p for g in opt.param_groups for p in g["params"]]
        assert [id(p) for p in params] == ids_before[name]
        assert all(p is q for p, q in zip(params, pairs[name], strict=True))
        assert opt.state[params[0]]["step"] == source_step(source, name)
    before = [p.detach().clone() for p in agent.critic.parameters()]
    agent.update(_batch(16, seed=1))
    assert all(not torch.equal(p, b) for p, b in zip(agent.critic.parameters(), before, strict=True))
    assert agent.num_critic_updates == 4 and agent.num_actor_updates == 2


def _optimisers(agent: RLPDAgent) -> list[tuple[str, torch.optim.Optimizer]]:
    return [
        ("actor", agent.actor_optimizer),
        ("critic", agent.critic_optimizer),
        ("temperature", agent.temperature_optimizer),
    ]


def source_step(agent: RLPDAgent, name: str) -> torch.Tensor:
    opt = dict(_optimisers(agent))[name]
    first = opt.param_groups[0]["params"][0]
    return opt.state[first]["step"]


def test_load_state_dict_rejects_other_dims() -> None:
    with pytest.raises(ValueError, match="obs_dim/act_dim"):
        RLPDAgent(4, 2, small_config()).load_state_dict(RLPDAgent(3, 2, small_config()).state_dict())


def test_config_validation_and_round_trip() -> None:
    cfg = RLPDConfig(hidden_dims=[64, 32], target_entropy=-1.5)
    assert cfg.hidden_dims == (64, 32)
    assert RLPDConfig.from_dict(cfg.to_dict()) == cfg
    assert RLPDConfig().resolved_target_entropy(4) == -2.0
    for bad in (
        {"critic_subset": 11},
        {"gamma": 1.0},
        {"tau": 0.0},
        {"demo_fraction": 1.5},
        {"utd_ratio": 0},
        {"device": "tpu"},
        {"num_threads": 0},
        {"actor_lr": -1.0},
        {"hidden_dims": ()},
    ):
        with pytest.raises(ValueError):
            RLPDConfig(**bad)
    with pytest.raises(ValueError, match="unknown RLPDConfig field"):
        RLPDConfig.from_dict({"gama": 0.9})
