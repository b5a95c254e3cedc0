"""The ensemble layers equal independent per-member layers; the tanh-Gaussian log-density is right and stable."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from rl_helpers import copy_members, member_weights
from torch import nn

from flora.rl.networks import (
    EnsembleCritic,
    EnsembleLinear,
    TanhGaussianActor,
    group_sizes,
    tanh_gaussian_log_prob,
)


def _member_forward(critic: EnsembleCritic, e: int, x: torch.Tensor) -> torch.Tensor:
    """Member e as a plain per-critic MLP of nn.functional ops (the 'loop' reference)."""
    h = x
    layers = member_weights(critic, e)
    for w, b, norm in layers[:-1]:
        h = F.linear(h, w.T, b)
        if norm is not None:
            h = F.layer_norm(h, (h.shape[-1],), norm[0], norm[1])
        h = F.relu(h)
    w, b, _ = layers[-1]
    return F.linear(h, w.T, b).squeeze(-1)


def test_ensemble_linear_equals_independent_linear_layers() -> None:
    torch.manual_seed(0)
    layer = EnsembleLinear(5, 7, 3)
    linears = []
    for e in range(5):
        lin = nn.Linear(7, 3)
        with torch.no_grad():
            lin.weight.copy_(layer.weight[e].T)
            lin.bias.copy_(layer.bias[e, 0])
        linears.append(lin)
    shared = torch.randn(11, 7)
    per_member = torch.randn(5, 11, 7)
    torch.testing.assert_close(layer(shared), torch.stack([lin(shared) for lin in linears]))
    torch.testing.assert_close(layer(per_member), torch.stack([lin(per_member[e]) for e, lin in enumerate(linears)]))
    subset = torch.tensor([3, 1])
    torch.testing.assert_close(layer(shared, subset), torch.stack([linears[3](shared), linears[1](shared)]))
    bound = 1 / math.sqrt(7)
    assert layer.weight.abs().max() <= bound and layer.bias.abs().max() <= bound


@pytest.mark.parametrize("group_size", [None, 2, 3, 1])
def test_batched_critic_equals_per_critic_loop(group_size: int | None) -> None:
    torch.manual_seed(1)
    critic = EnsembleCritic(6, 2, (16, 16), num_members=5, layer_norm=True, group_size=group_size)
    with torch.no_grad():  # non-trivial LayerNorm affines, so a mix-up between members would show
        for p in critic.parameters():
            p.add_(0.1 * torch.randn_like(p))
    obs, act = torch.randn(9, 6), torch.rand(9, 2) * 2 - 1
    q = critic(obs, act)
    assert q.shape == (5, 9)
    x = torch.cat([obs, act], -1)
    reference = torch.stack([_member_forward(critic, e, x) for e in range(5)])
    torch.testing.assert_close(q, reference)
    # a subset comes back in the order asked for, whatever the groups
    torch.testing.assert_close(critic(obs, act, [4, 0, 2]), reference[[4, 0, 2]])

    # gradients of the summed per-member losses equal each member's own backward
    target = torch.randn(9)
    critic.zero_grad()
    ((q - target) ** 2).mean(dim=1).sum().backward()
    for e in range(5):
        layers = member_weights(critic, e)
        leaves = [t.detach().clone().requires_grad_(True) for w, b, _ in layers for t in (w, b)]
        h = x
        for k in range(len(layers)):
            w, b = leaves[2 * k], leaves[2 * k + 1]
            h = F.linear(h, w.T, b)
            if k < len(layers) - 1:
                norm = layers[k][2]
                h = F.relu(F.layer_norm(h, (h.shape[-1],), norm[0].detach(), norm[1].detach()))
        ((h.squeeze(-1) - target) ** 2).mean().backward()
        g, i = critic.locate(e)
        group = critic.groups[g]
        torch.testing.assert_close(group.hidden[0].weight.grad[i], leaves[0].grad)
        torch.testing.assert_close(group.hidden[1].weight.grad[i], leaves[2].grad)
        torch.testing.assert_close(group.head.bias.grad[i, 0], leaves[-1].grad)


def test_grouping_does_not_change_the_function() -> None:
    torch.manual_seed(2)
    one = EnsembleCritic(4, 3, (8,), num_members=7, group_size=None)
    grouped = EnsembleCritic(4, 3, (8,), num_members=7, group_size=3)
    copy_members(one, grouped)
    obs, act = torch.randn(5, 4), torch.rand(5, 3)
    torch.testing.assert_close(one(obs, act), grouped(obs, act))
    assert group_sizes(10, 3) == [3, 3, 3, 1] and group_sizes(10, None) == [10] and group_sizes(2, 5) == [2]


def test_critic_without_layer_norm_has_no_norm_parameters() -> None:
    critic = EnsembleCritic(3, 1, (8, 8), num_members=2, layer_norm=False)
    assert all("norms" not in name for name, _ in critic.named_parameters())
    assert critic(torch.randn(4, 3), torch.randn(4, 1)).shape == (2, 4)


def test_tanh_gaussian_log_prob_matches_torch_distributions() -> None:
    torch.manual_seed(3)
    mean, log_std = torch.randn(64, 3, dtype=torch.float64), 0.3 * torch.randn(64, 3, dtype=torch.float64)
    u = mean + log_std.exp() * torch.randn(64, 3, dtype=torch.float64)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()), [torch.distributions.TanhTransform()]
    )
    torch.testing.assert_close(tanh_gaussian_log_prob(u, mean, log_std), dist.log_prob(torch.tanh(u)).sum(-1))


def test_tanh_gaussian_density_integrates_to_one() -> None:
    # 1-D: ∫_{-1}^{1} π(a) da = ∫ π(tanh u) (1 − tanh² u) du = 1, integrated over u (no atanh, no endpoint blow-up)
    mean, log_std = torch.tensor([[0.7]], dtype=torch.float64), torch.tensor([[math.log(1.5)]], dtype=torch.float64)
    u = torch.linspace(-15, 15, 200_001, dtype=torch.float64).reshape(-1, 1)
    density_a = tanh_gaussian_log_prob(u, mean, log_std).exp()
    jacobian = 1 - torch.tanh(u.squeeze(-1)) ** 2
    integral = torch.trapezoid(density_a * jacobian, u.squeeze(-1))
    assert abs(float(integral) - 1.0) < 1e-6


def test_tanh_gaussian_log_prob_is_finite_and_exact_where_tanh_saturates() -> None:
    u = torch.tensor([[-30.0, -12.0, 9.5, 25.0]])
    zeros = torch.zeros_like(u)
    got = tanh_gaussian_log_prob(u, zeros, zeros)
    assert torch.isfinite(got).all()
    # float64 reference with log(1 - tanh²u) = −2 log cosh u = −2 (|u| + log1p(e^{−2|u|}) − log 2)
    u64 = u.double()
    log_cosh = u64.abs() + torch.log1p(torch.exp(-2 * u64.abs())) - math.log(2)
    reference = (-0.5 * u64**2 - 0.5 * math.log(2 * math.pi) + 2 * log_cosh).sum(-1)
    torch.testing.assert_close(got.double(), reference, rtol=1e-6, atol=1e-3)


def test_actor_actions_are_in_range_and_deterministic_is_tanh_of_mean() -> None:
    torch.manual_seed(4)
    actor = TanhGaussianActor(5, 3, (16,))
    obs = 10 * torch.randn(50, 5)
    gen = torch.Generator().manual_seed(0)
    action, log_prob = actor(obs, generator=gen)
    assert action.shape == (50, 3) and log_prob.shape == (50,)
    assert action.abs().max() <= 1.0 and torch.isfinite(log_prob).all()
    mode, _ = actor(obs, deterministic=True)
    torch.testing.assert_close(mode, torch.tanh(actor.distribution_params(obs)[0]))
    # reparameterised: the sampled action carries a gradient to the actor's parameters
    action.sum().backward()
    assert actor.mean.weight.grad is not None and actor.mean.weight.grad.abs().sum() > 0
