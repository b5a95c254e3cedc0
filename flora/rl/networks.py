"""Networks of the RLPD learner: a batched critic ensemble and a tanh-squashed Gaussian actor.

Why an ensemble *layer* and not a list of critics
-------------------------------------------------
RLPD (Ball et al. 2023, "Efficient Online RL with Offline Data", sec. 4) uses E = 10 critics with
LayerNorm and takes the min over a random subset of 2 of the *target* critics. In JAX it is
written with ``nn.vmap`` over one critic; the torch equivalent is to stack the E members' weights
into one ``(E, in, out)`` tensor and run every member in one batched matmul (``torch.baddbmm``).
That removes the per-critic Python loop (10× the dispatcher and autograd bookkeeping) and lets
BLAS see one big problem. Member ``e`` of an :class:`EnsembleLinear` is exactly the linear map
``x @ weight[e] + bias[e]``: a test pins that it equals E independent ``nn.Linear`` layers.
On CPUs the members are batched in cache-sized groups (:class:`EnsembleCritic` says why).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "EnsembleCritic",
    "EnsembleLayerNorm",
    "EnsembleLinear",
    "EnsembleMLP",
    "TanhGaussianActor",
    "group_sizes",
    "tanh_gaussian_log_prob",
]

LOG_STD_MIN = -20.0
"""Lower clip of the actor's log standard deviation (jaxrl5/RLPD ``TanhNormal``: -20)."""
LOG_STD_MAX = 2.0
"""Upper clip of the actor's log standard deviation (jaxrl5/RLPD ``TanhNormal``: 2)."""


def _members(index: torch.Tensor | None, tensor: torch.Tensor) -> torch.Tensor:
    """``tensor`` restricted to the ensemble members in ``index`` (all of them when None)."""
    return tensor if index is None else tensor.index_select(0, index)


class EnsembleLinear(nn.Module):
    """E independent linear layers ``y_e = x_e @ weight[e] + bias[e]`` computed in one batched matmul.

    ``weight`` is ``(E, in, out)`` (note: transposed with respect to ``nn.Linear.weight``, so the
    forward pass is a plain ``bmm`` without a transpose) and ``bias`` is ``(E, 1, out)``.
    Each member is initialised like ``nn.Linear`` (uniform in ±1/sqrt(in) for weight and bias).
    """

    def __init__(self, num_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.num_members = num_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """``nn.Linear``'s default init per member: kaiming_uniform(a=√5) ≡ U(±1/√in), bias U(±1/√in)."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """Apply the members (all, or those in the 1-D index tensor ``members``) to ``x``.

        ``x`` is ``(B, in)`` (the same input for every member) or ``(E', B, in)`` (one input per
        member, E' = number of selected members). Returns ``(E', B, out)``.
        """
        weight = _members(members, self.weight)
        bias = _members(members, self.bias)
        if x.dim() == 2:
            # A shared input is broadcast without a copy (stride 0). Measured here, this beats one
            # (B, in) @ (in, E*out) GEMM, whose (B, E, out) result needs a transposing copy.
            x = x.expand(weight.shape[0], *x.shape)
        if x.dim() != 3 or x.shape[0] != weight.shape[0]:
            raise ValueError(f"EnsembleLinear expects (B, in) or ({weight.shape[0]}, B, in), got {tuple(x.shape)}")
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"num_members={self.num_members}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last dimension with a separate affine (scale, shift) for every member.

    ``F.layer_norm`` takes one affine for the whole tensor, so it runs without one and the
    per-member ``(E, 1, H)`` scale and shift are applied with one ``addcmul``.
    """

    def __init__(self, num_members: int, features: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.features = features
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(num_members, 1, features))
        self.bias = nn.Parameter(torch.zeros(num_members, 1, features))

    def forward(self, x: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """Normalise ``(E', B, H)`` per row and apply each member's affine."""
        normed = F.layer_norm(x, (self.features,), eps=self.eps)
        return torch.addcmul(_members(members, self.bias), normed, _members(members, self.weight))


class EnsembleMLP(nn.Module):
    """A group of Q-networks with stacked weights: ``concat(obs, action)`` → [Linear → LayerNorm → ReLU]* → Linear.

    The layout of every member matches RLPD's critic (``MLP(hidden_dims, use_layer_norm=True)`` and a
    scalar head). ``forward`` returns ``(E', B)``: one Q-value per (selected) member and sample.
    """

    def __init__(
        self, obs_dim: int, act_dim: int, hidden_dims: Sequence[int], num_members: int, layer_norm: bool = True
    ) -> None:
        super().__init__()
        self.num_members = num_members
        dims = [obs_dim + act_dim, *hidden_dims]
        self.hidden = nn.ModuleList(EnsembleLinear(num_members, i, o) for i, o in itertools.pairwise(dims))
        self.norms = nn.ModuleList(EnsembleLayerNorm(num_members, o) for o in dims[1:]) if layer_norm else None
        self.head = EnsembleLinear(num_members, dims[-1], 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, members: torch.Tensor | None = None) -> torch.Tensor:
        """Q-values ``(E', B)`` of the members in ``members`` (1-D index tensor; all when None)."""
        h = torch.cat([obs, action], dim=-1)
        for i, layer in enumerate(self.hidden):
            h = layer(h, members)
            if self.norms is not None:
                h = self.norms[i](h, members)
            h = F.relu(h)
        return self.head(h, members).squeeze(-1)


def group_sizes(num_members: int, group_size: int | None) -> list[int]:
    """Split ``num_members`` into groups of ``group_size`` (the last one may be smaller); None means one group."""
    if num_members < 1 or (group_size is not None and group_size < 1):
        raise ValueError(f"need num_members >= 1 and group_size >= 1 or None, got {num_members}, {group_size}")
    size = num_members if group_size is None else min(group_size, num_members)
    return [min(size, num_members - start) for start in range(0, num_members, size)]


class EnsembleCritic(nn.Module):
    """The critic ensemble: E members stored in groups of ``group_size`` members with stacked weights.

    Why groups (measured on these CPU cores, see bench/learner_speed.py): one batched matmul over all
    10 members makes every activation a (10, 256, 256) float32 tensor, 2.6 MB, larger than a core's
    2 MB L2 cache; LayerNorm, ReLU and their backward passes then stream from memory and cost more
    than the matmuls. Groups of 2 keep each group's activations in cache while still batching the
    members of a group, and the agent runs forward *and* backward one group at a time. On a GPU one
    group of all members (``group_size=None``) is best. The function computed does not depend on the
    grouping: member ``e`` is always the same MLP, and the outputs are in member order.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_dims: Sequence[int],
        num_members: int,
        layer_norm: bool = True,
        group_size: int | None = None,
    ) -> None:
        super().__init__()
        if not hidden_dims:
            raise ValueError("EnsembleCritic needs at least one hidden layer")
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.num_members = num_members
        sizes = group_sizes(num_members, group_size)
        self.groups = nn.ModuleList(EnsembleMLP(obs_dim, act_dim, hidden_dims, n, layer_norm) for n in sizes)
        # member e lives in group _where[e][0] at position _where[e][1]
        self._where = [(g, i) for g, n in enumerate(sizes) for i in range(n)]

    def locate(self, member: int) -> tuple[int, int]:
        """``(group index, position in that group)`` of ensemble member ``member``."""
        return self._where[member]

    def forward(self, obs: torch.Tensor, action: torch.Tensor, members: Sequence[int] | None = None) -> torch.Tensor:
        """Q-values ``(E', B)``: rows for ``members`` in the order given (all members, in order, when None)."""
        if members is None:
            return torch.cat([group(obs, action) for group in self.groups], dim=0)
        members = [int(m) for m in members]
        rows: dict[int, torch.Tensor] = {}
        for g, group in enumerate(self.groups):
            local = [(m, i) for m in members for (gg, i) in [self._where[m]] if gg == g]
            if local:
                index = torch.tensor([i for _, i in local], device=obs.device)
                q = group(obs, action, index)
                rows.update({m: q[k] for k, (m, _) in enumerate(local)})
        return torch.stack([rows[m] for m in members], dim=0)


class TanhGaussianActor(nn.Module):
    """π(a|s): a Gaussian over pre-squash actions u, squashed to a = tanh(u) ∈ (-1, 1)^act_dim.

    The MLP (no LayerNorm by default, as RLPD's actor) outputs the mean and log-std of u; log-std
    is clipped to [LOG_STD_MIN, LOG_STD_MAX]. The log-density of a includes the change of variables
    ``log π(a|s) = log N(u; μ, σ) − Σ_i log(1 − tanh(u_i)²)``.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_dims: Sequence[int], layer_norm: bool = False) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        layers: list[nn.Module] = []
        d = obs_dim
        for h in hidden_dims:
            layers.append(nn.Linear(d, h))
            if layer_norm:
                layers.append(nn.LayerNorm(h))
            layers.append(nn.ReLU())
            d = h
        self.trunk = nn.Sequential(*layers)
        self.mean = nn.Linear(d, act_dim)
        self.log_std = nn.Linear(d, act_dim)

    def distribution_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and (clipped) log-std of the pre-squash Gaussian, each ``(B, act_dim)``."""
        h = self.trunk(obs)
        return self.mean(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(
        self, obs: torch.Tensor, deterministic: bool = False, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample (reparameterised, so gradients flow) ``a = tanh(μ + σ ε)``; return ``(a, log π(a|s))``.

        ``deterministic`` uses ε = 0 (the mode of u, squashed). Shapes: ``(B, act_dim)`` and ``(B,)``.
        """
        mean, log_std = self.distribution_params(obs)
        if deterministic:
            u = mean
        else:
            eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
            u = mean + log_std.exp() * eps
        return torch.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)


def tanh_gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log-density of ``a = tanh(u)`` for ``u ~ N(mean, exp(log_std)²)``, summed over the last dimension.

    TRAP: the textbook ``log(1 - tanh(u)**2 + 1e-6)`` (and ``atanh(a)`` of a stored action) loses all
    precision once |u| > ~9, where tanh(u) rounds to ±1 in float32. Use the identity
    ``log(1 - tanh(u)²) = 2 (log 2 − u − softplus(−2u))``, exact and finite for every u
    (the same one TensorFlow Probability's ``Tanh`` bijector uses). Always pass the pre-squash u.
    """
    z = (u - mean) * torch.exp(-log_std)
    gaussian = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2.0 * math.pi)
    log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (gaussian - log_det).sum(dim=-1)
