"""RLPD: SAC with a LayerNorm critic ensemble, a high update-to-data ratio and no entropy backup.

Ball, Smith, Kostrikov & Levine 2023, "Efficient Online Reinforcement Learning with Offline Data"
(reference implementation: github.com/ikostrikov/rlpd, ``rlpd/agents/sac/sac_learner.py``), as used
on real robots by SERL (Luo et al. 2024, ``serl_launcher/agents/continuous/sac.py``).

One call of :meth:`RLPDAgent.update` on a batch of ``utd_ratio × batch_size`` transitions does, in
order (RLPD's ``SACLearner.update``)::

    for i in range(utd_ratio):                       # critic-only steps (SERL: networks_to_update={"critic"})
        minibatch_i = rows [i·B, (i+1)·B)
        a', log π(a'|s') ~ π(·|s')                    # current actor
        subset = random k of the E target critics     # k = critic_subset (RLPD 2, FLORA 3)
        y = r + γ (1 − terminated) min_{e∈subset} Q'_e(s', a')      [− γ(1−terminated) α log π(a'|s') if backup_entropy]
        L_Q = mean_{e, batch} (Q_e(s, a) − y)²         # every member regresses on the same y
        Adam step on the critics; Polyak θ' ← (1 − τ) θ' + τ θ
    on the last minibatch:
        L_π = mean(α log π(a|s) − mean_e Q_e(s, a)),  a ~ π(·|s) reparameterised
        L_α = α · (H − H_target),  H = −mean log π(a|s)  (α = exp(log α))

TRAPS (each pinned by a test):
- ``terminated`` cuts the bootstrap, ``truncated`` does not (a time-limit cut is not the end of the MDP).
- The actor loss back-propagates *through* the critics to the action; the critics' own weights must
  not receive (or even compute) gradients there — they are frozen for that pass.
- The TD target's min is over a fresh random subset of the *target* critics each update; the
  subset is drawn from the agent's generator so a resumed run draws the same subsets.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

from flora.rl.config import RLPDConfig, resolve_device
from flora.rl.networks import EnsembleCritic, TanhGaussianActor

__all__ = ["RLPDAgent", "polyak_update", "td_target"]


def td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    next_q: torch.Tensor,
    gamma: float,
    next_log_prob: torch.Tensor | None = None,
    temperature: torch.Tensor | float = 0.0,
) -> torch.Tensor:
    """The soft TD target ``r + γ (1 − terminated) (Q'(s', a') − α log π(a'|s'))``, shape ``(B,)``.

    ``next_log_prob=None`` is RLPD's no-entropy-backup target ``r + γ (1 − terminated) Q'(s', a')``.
    TRAP (CleanRL): only ``terminated`` enters here. A truncated transition (time limit) still
    bootstraps from ``s'``; passing ``terminated | truncated`` would teach the critic that the world
    ends at the horizon.
    """
    backup = next_q if next_log_prob is None else next_q - temperature * next_log_prob
    return reward + gamma * (1.0 - terminated) * backup


@torch.no_grad()
def polyak_update(target: Iterable[torch.Tensor], online: Iterable[torch.Tensor], tau: float) -> None:
    """In place ``θ' ← (1 − τ) θ' + τ θ`` for each pair (``lerp_`` computes exactly θ' + τ (θ − θ'))."""
    for t, p in zip(target, online, strict=True):
        t.lerp_(p, tau)


@contextlib.contextmanager
def _frozen(module: nn.Module) -> Iterator[None]:
    """Within the block, ``module``'s parameters need no gradient (gradients still flow through its inputs)."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def _adam(params: Iterable[torch.Tensor], lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam; the fused kernel (one op for all parameters, measured faster here) where the device has one."""
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))


class RLPDAgent:
    """Actor, critic ensemble, target ensemble, temperature and their optimisers, plus update counters.

    Randomness (initialisation aside, which uses ``config.seed`` directly) comes from two
    ``torch.Generator`` s — one on the agent's device for action noise, one on the CPU for the target
    subsets — and both are part of :meth:`state_dict`, so a restored agent continues bit-identically.

    Invariant (pinned by a test): after :meth:`load_state_dict` each optimiser still steps the very
    parameter tensors of the agent's modules (state is loaded in place, nothing is rebuilt).
    """

    def __init__(self, obs_dim: int, act_dim: int, config: RLPDConfig | None = None) -> None:
        self.config = config or RLPDConfig()
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.device = resolve_device(self.config.device)
        cfg = self.config
        with torch.random.fork_rng(devices=[]):  # seeded init without touching the caller's global RNG
            torch.manual_seed(cfg.seed)
            self.actor = TanhGaussianActor(obs_dim, act_dim, cfg.hidden_dims, cfg.actor_layer_norm)
            self.critic = EnsembleCritic(
                obs_dim,
                act_dim,
                cfg.hidden_dims,
                cfg.num_critics,
                cfg.layer_norm,
                cfg.resolved_group_size(self.device),
            )
        self.actor.to(self.device)
        self.critic.to(self.device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_temperature = nn.Parameter(
            torch.tensor(float(np.log(cfg.init_temperature)), dtype=torch.float32, device=self.device)
        )
        self.target_entropy = cfg.resolved_target_entropy(act_dim)
        self.actor_optimizer = _adam(self.actor.parameters(), cfg.actor_lr, self.device)
        self.critic_optimizer = _adam(self.critic.parameters(), cfg.critic_lr, self.device)
        self.temperature_optimizer = _adam([self.log_temperature], cfg.temperature_lr, self.device)
        self.generator = torch.Generator(device=self.device)  # action noise
        self.generator.manual_seed(cfg.seed + 1)
        self.subset_generator = torch.Generator()  # target-critic subsets (CPU)
        self.subset_generator.manual_seed(cfg.seed + 2)
        self.num_critic_updates = 0
        self.num_actor_updates = 0
        # Observation standardisation (x − loc) / scale, identity until set (see RLPDConfig.obs_norm).
        self.obs_loc = torch.zeros(self.obs_dim, device=self.device)
        self.obs_scale = torch.ones(self.obs_dim, device=self.device)

    def set_observation_normalisation(self, loc: np.ndarray, scale: np.ndarray) -> None:
        """Fix the standardisation ``(obs − loc) / scale`` applied wherever an observation enters the networks."""
        loc_t = torch.as_tensor(np.asarray(loc, np.float32), device=self.device).reshape(-1)
        scale_t = torch.as_tensor(np.asarray(scale, np.float32), device=self.device).reshape(-1)
        if loc_t.shape != (self.obs_dim,) or scale_t.shape != (self.obs_dim,):
            raise ValueError(f"observation normalisation must have {self.obs_dim} values each")
        if not (torch.isfinite(loc_t).all() and torch.isfinite(scale_t).all() and (scale_t > 0).all()):
            raise ValueError("observation normalisation must be finite with a positive scale")
        self.obs_loc, self.obs_scale = loc_t, scale_t

    def _normalise(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_loc) / self.obs_scale

    def standardise(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` as the networks see it (after the fixed standardisation), for diagnostics."""
        x = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        return self._normalise(x).cpu().numpy()

    @property
    def temperature(self) -> float:
        """Current α = exp(log α)."""
        return float(self.log_temperature.detach().exp())

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Action(s) in [-1, 1] for one observation ``(obs_dim,)`` or a batch ``(N, obs_dim)``, as float32."""
        x = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        if x.shape[-1] != self.obs_dim or x.dim() not in (1, 2):
            raise ValueError(f"act: obs must be ({self.obs_dim},) or (N, {self.obs_dim}), got {tuple(x.shape)}")
        action, _ = self.actor(self._normalise(x.reshape(-1, self.obs_dim)), deterministic=deterministic,
                               generator=self.generator)
        out = action.cpu().numpy()
        return out[0] if x.dim() == 1 else out

    # ------------------------------------------------------------------ learning
    def update(self, batch: Mapping[str, Any]) -> dict[str, float]:
        """``utd_ratio`` critic updates on consecutive minibatches, then one actor + temperature update on the last.

        Splitting one sampled batch into ``utd_ratio`` minibatches is RLPD's choice (``SACLearner.update``);
        every minibatch must itself be demo/online mixed, which ``sample_mixed`` guarantees.

        ``batch`` holds ``utd_ratio × batch_size`` rows (``sample_mixed`` builds it): ``obs``
        ``(N, obs_dim)``, ``action`` ``(N, act_dim)``, ``reward`` ``(N,)``, ``next_obs`` ``(N, obs_dim)``,
        ``terminated`` ``(N,)``; ``truncated`` may be present and is not used (truncation bootstraps).
        Returns float metrics of the last critic update and of the actor/temperature update.
        """
        utd, bsz = self.config.utd_ratio, self.config.batch_size
        data = self._tensors(batch, utd * bsz)
        critic_info: dict[str, float] = {}
        for i in range(utd):
            minibatch = {k: v[i * bsz : (i + 1) * bsz] for k, v in data.items()}
            critic_info = self.update_critic(minibatch)
        actor_info = self.update_actor_and_temperature(minibatch["obs"])
        return {**critic_info, **actor_info}

    def update_critic(self, minibatch: Mapping[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of every critic on a minibatch of tensors, then the Polyak target update."""
        cfg = self.config
        obs, action, reward = minibatch["obs"], minibatch["action"], minibatch["reward"]
        next_obs, terminated = minibatch["next_obs"], minibatch["terminated"]
        bsz = reward.shape[0]
        with torch.no_grad():
            next_action, next_log_prob = self.actor(next_obs, generator=self.generator)
            # Drawn on the CPU generator: a few ints, and no device sync to turn them into indices.
            subset = torch.randperm(cfg.num_critics, generator=self.subset_generator)[: cfg.critic_subset].tolist()
            next_q = self.target_critic(next_obs, next_action, subset).min(dim=0).values
            target = td_target(
                reward,
                terminated,
                next_q,
                cfg.gamma,
                next_log_prob if cfg.backup_entropy else None,
                self.log_temperature.exp(),
            )
        assert target.shape == (bsz,), f"TD target has shape {tuple(target.shape)}, expected ({bsz},)"
        # Loss: mean over members and samples of (Q_e − y)², as RLPD. It is a sum of per-member terms,
        # so each group of members runs forward and backward on its own (cache-sized, see
        # EnsembleCritic) and the gradients are exactly those of the whole loss.
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss_sum = torch.zeros((), device=self.device)
        q_sum = torch.zeros((), device=self.device)
        for group in self.critic.groups:
            q = group(obs, action)
            assert q.shape == (group.num_members, bsz), f"Q has shape {tuple(q.shape)}"
            loss = (q - target).pow(2).sum() / (cfg.num_critics * bsz)
            loss.backward()
            loss_sum += loss.detach()
            q_sum += q.detach().sum()
        self.critic_optimizer.step()
        polyak_update(self.target_critic.parameters(), self.critic.parameters(), cfg.tau)
        self.num_critic_updates += 1
        return {
            "critic_loss": float(loss_sum),
            "q_mean": float(q_sum) / (cfg.num_critics * bsz),
            "target_q": float(target.mean()),
        }

    def update_actor_and_temperature(self, obs: torch.Tensor) -> dict[str, float]:
        """One step of the actor (through the frozen critics) and one of log α."""
        cfg = self.config
        bsz = obs.shape[0]
        alpha = self.log_temperature.detach().exp()
        action, log_prob = self.actor(obs, generator=self.generator)
        assert action.shape == (bsz, self.act_dim) and log_prob.shape == (bsz,)
        # L_π = mean_b(α log π(a_b|s_b)) − mean_{e,b} Q_e(s_b, a_b). The Q term is back-propagated group
        # by group to a detached copy of the action, then from the action into the actor. The critics are
        # frozen: their weights get no gradient (and none is computed).
        action_leaf = action.detach().requires_grad_(True)
        q_sum = torch.zeros((), device=self.device)
        with _frozen(self.critic):
            for group in self.critic.groups:
                q = group(obs, action_leaf)
                (-q.sum() / (cfg.num_critics * bsz)).backward()
                q_sum += q.detach().sum()
        q_mean = q_sum / (cfg.num_critics * bsz)
        self.actor_optimizer.zero_grad(set_to_none=True)
        entropy_term = (alpha * log_prob).mean()
        torch.autograd.backward([entropy_term, action], [torch.ones_like(entropy_term), action_leaf.grad])
        self.actor_optimizer.step()
        actor_loss = entropy_term.detach() - q_mean

        entropy = -log_prob.detach().mean()
        temperature_loss = self.log_temperature.exp() * (entropy - self.target_entropy)
        self.temperature_optimizer.zero_grad(set_to_none=True)
        temperature_loss.backward()
        self.temperature_optimizer.step()
        self.num_actor_updates += 1
        return {
            "actor_loss": float(actor_loss),
            "entropy": float(entropy),
            "temperature": self.temperature,
            "temperature_loss": float(temperature_loss.detach()),
        }

    def _tensors(self, batch: Mapping[str, Any], rows: int) -> dict[str, torch.Tensor]:
        """Float32 tensors on the device, with the shapes checked where data enters the update."""
        expected = {
            "obs": (rows, self.obs_dim),
            "action": (rows, self.act_dim),
            "reward": (rows,),
            "next_obs": (rows, self.obs_dim),
            "terminated": (rows,),
        }
        out = {}
        for key, shape in expected.items():
            if key not in batch:
                raise KeyError(f"update: batch has no {key!r}")
            value = torch.as_tensor(np.asarray(batch[key]) if not torch.is_tensor(batch[key]) else batch[key])
            if tuple(value.shape) != shape:
                raise ValueError(
                    f"update: {key} has shape {tuple(value.shape)}, expected {shape} "
                    f"(utd_ratio {self.config.utd_ratio} × batch_size {self.config.batch_size} rows)"
                )
            out[key] = value.to(device=self.device, dtype=torch.float32)
        out["obs"], out["next_obs"] = self._normalise(out["obs"]), self._normalise(out["next_obs"])
        return out

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: networks, optimisers, temperature, RNG, counters, config."""
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "config": self.config.to_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_temperature": self.log_temperature.detach().clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "temperature_optimizer": self.temperature_optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "subset_generator": self.subset_generator.get_state(),
            "num_critic_updates": self.num_critic_updates,
            "num_actor_updates": self.num_actor_updates,
            "obs_loc": self.obs_loc.detach().cpu().clone(),
            "obs_scale": self.obs_scale.detach().cpu().clone(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore in place from :meth:`state_dict` (dims must match; the config is the caller's to compare)."""
        if (state["obs_dim"], state["act_dim"]) != (self.obs_dim, self.act_dim):
            raise ValueError(
                f"agent state is for obs_dim/act_dim {(state['obs_dim'], state['act_dim'])}, "
                f"this agent has {(self.obs_dim, self.act_dim)}"
            )
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        with torch.no_grad():
            self.log_temperature.copy_(state["log_temperature"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.temperature_optimizer.load_state_dict(state["temperature_optimizer"])
        self.generator.set_state(state["generator"].cpu())
        self.subset_generator.set_state(state["subset_generator"].cpu())
        self.num_critic_updates = int(state["num_critic_updates"])
        self.num_actor_updates = int(state["num_actor_updates"])
        if "obs_loc" in state:  # states saved before standardisation existed keep the identity
            self.set_observation_normalisation(state["obs_loc"].numpy(), state["obs_scale"].numpy())
