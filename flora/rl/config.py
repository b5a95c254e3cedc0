"""The one configuration of the RLPD learner (agent, buffers, sampling, threads, device).

Every field is a plain type (int, float, bool, str, tuple of ints, or None) documented once here:
the learner node declares its ROS parameters from these fields and the CLI builds its options from
them, so there is no second copy of a default anywhere. Defaults follow RLPD (Ball et al. 2023,
Table 4 / ``configs/rlpd_config.py``) unless a comment says why they differ.
"""

from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch

__all__ = ["CPU_CRITIC_GROUP_SIZE", "RLPDConfig", "apply_threads", "resolve_device"]

CPU_CRITIC_GROUP_SIZE = 2
"""Critics per batched group on CPU when ``critic_group_size`` is 0 (measured: bench/learner_speed.py --group-sizes)."""


@dataclass(frozen=True)
class RLPDConfig:
    """Hyper-parameters of RLPD: SAC + LayerNorm critic ensemble + high UTD + symmetric sampling (FLORA departs from
    RLPD's values in init_temperature and critic_subset, each by measurement)."""

    hidden_dims: tuple[int, ...] = (256, 256)
    """Widths of the hidden layers of the actor and of every critic (RLPD: (256, 256))."""
    num_critics: int = 10
    """Number E of critics in the ensemble (RLPD: 10)."""
    critic_subset: int = 3
    """Size of the random subset of target critics whose min forms the TD target (must be <= num_critics). RLPD uses
    2; FLORA 3, a little more pessimism. Measured (bench/rl_sim.py, box_open, FLORA reward, 12k env steps, UTD 2,
    session 18): with 2, RL seed 3 collapsed between 8k and 10k env steps (15/20 → 0/20) — its policy drove the hand
    into the workspace's far bottom corner, past the box, where the bridge clips every action and nothing moves,
    while the critics' mean Q stayed at a success's return (2.33): an over-estimate the zero rewards there correct
    only at γ per target update; with 3 the same run held 20/20 from 6k on (final mean Q 1.57), RL seeds 0 / 1 / 2
    ended at 20 / 20 / 20 of 20 (17 / 19 / 19 with 2) and the sparse reward at 20/20 as with 2."""
    utd_ratio: int = 2
    """Critic updates per environment step (update-to-data ratio; RLPD uses 20 on GPUs). On one of these CPU cores a
    critic update takes ~21–25 ms and the actor update ~15 ms (bench/learner_speed.py, shared machine), so a 10 Hz
    real-time loop sustains at most 3; the default 2 leaves room for the perception nodes on the same machine.
    Lockstep runs wait for the learner and can raise it freely."""
    batch_size: int = 256
    """Transitions per critic update (minibatch). One learner step samples utd_ratio × batch_size of them."""
    gamma: float = 0.99
    """Discount factor γ in [0, 1). Must equal the γ of the PBRS-MS shaping, or policy invariance is lost."""
    tau: float = 0.005
    """Polyak rate of the target critics: θ' ← (1 − τ) θ' + τ θ after every critic update."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic ensemble."""
    temperature_lr: float = 3e-4
    """Adam learning rate of log α (the SAC temperature)."""
    init_temperature: float = 0.01
    """Initial temperature α > 0. RLPD's Gym runs use 1.0; SERL's real-robot runs use 1e-2, and so does FLORA: its
    shaped rewards are ~0.01–0.03 per step (PBRS over φ in [0, 1] across a ~30-step demo), so α = 1 makes the
    entropy bonus ~100× the reward. Measured (bench/rl_sim.py, box_open, dense reward, UTD 2): with 1.0, α was still
    0.49 after 3000 env steps and the policy's entropy 2.75 nats (near uniform over the 4-D box) — most of a
    12k-step budget spent acting at random; with 0.01 the entropy reached the target within 3000 steps."""
    target_entropy: float | None = None
    """Entropy target of the temperature loss; None means −act_dim/2 (RLPD's ``target_entropy``; SAC's heuristic is
    −act_dim). Measured (bench/rl_sim.py, box_open, FLORA reward, RL seed 0, session 15): with −act_dim, α fell to
    0.005 by 3000 env steps and the policy, after 15 successes in a row, stopped lifting the lid and never did again
    (0/20 at 4k, 8k and 12k); with −act_dim/2, RL seeds 0 and 2 were at 20/20 at 8k, but seed 1, at 20/20 at 4k,
    collapsed near 5.6k (0/20 at 8k) — a reward the policy learnt to game, not the temperature (README,
    Performance)."""
    backup_entropy: bool = False
    """Subtract α·log π(a'|s') in the TD target. False is RLPD/SERL's "no entropy backup"."""
    demo_fraction: float = 0.5
    """Share of every minibatch drawn from the demo buffer (RLPD's symmetric sampling: 0.5). When one buffer is
    empty the whole minibatch comes from the other."""
    obs_norm: bool = True
    """Standardise every observation feature with the demo buffer's mean and std, fixed for the run (saved in the
    agent's state), before it enters the actor or the critics. The features are metres, a quaternion and fractions:
    over the 5 box_open demos their std is 0.2–5 cm for positions and 0.002 for the quaternion, so raw inputs differ
    between the states that matter by ~1e-2 of a unit and the first layers barely tell them apart (RLPD's Gym
    observations are O(1)). Without a demo buffer nothing is standardised. Its effect on learning was not measured
    apart from ``init_temperature``'s (bench/rl_sim.py ran both changes together)."""
    obs_norm_min_std: float = 0.01
    """Floor of the per-feature std used by ``obs_norm`` (1 cm for positions), so a feature that never moved in the
    demos (the orientation in box_open) is not blown up to noise."""
    layer_norm: bool = True
    """LayerNorm after every hidden layer of the critics (RLPD's key ingredient against Q over-estimation)."""
    critic_group_size: int = 0
    """Critics per batched matmul group (networks.EnsembleCritic); 0 = automatic: 2 on CPU (fastest on these
    cores, bench/learner_speed.py), all of them on CUDA. Only speed depends on it, not the function learned."""
    actor_layer_norm: bool = False
    """LayerNorm in the actor's hidden layers (RLPD: False)."""
    replay_capacity: int = 1_000_000
    """Capacity (transitions) of the online replay buffer; the oldest are overwritten when full."""
    learning_starts: int = 256
    """Online transitions collected before the first update (the demo half is available from the start)."""
    random_steps: int = 0
    """Env steps acting uniformly at random before the policy acts (0: the policy acts from the start, as SERL does
    with demos; RLPD's Gym runs use 5000)."""
    seed: int = 0
    """Seed of the network initialisation, the action noise, the subset draws and the replay sampling."""
    num_threads: int = 1
    """torch intra-op threads. Set explicitly: with 2 threads on these 2 cores while another process held one, critic
    updates fell from ~42/s (1 thread) to ~4/s (bench/learner_speed.py; NOTES.md saw 1.4/s with torch's default).
    Use more only on cores nothing else (perception nodes) needs."""
    num_interop_threads: int = 1
    """torch inter-op threads (eager training uses none; 1 avoids a second, idle pool). Set once per process."""
    device: str = "auto"
    """"auto" (CUDA when available, else CPU), "cpu", "cuda" or "cuda:N"."""

    def __post_init__(self) -> None:
        dims = self.hidden_dims
        if isinstance(dims, numbers.Integral):
            dims = (dims,)
        dims = tuple(int(d) for d in dims)
        if not dims or any(d < 1 for d in dims):
            raise ValueError(f"hidden_dims must be one or more positive widths, got {self.hidden_dims!r}")
        object.__setattr__(self, "hidden_dims", dims)
        for name in (
            "num_critics",
            "critic_subset",
            "utd_ratio",
            "batch_size",
            "replay_capacity",
            "num_threads",
            "num_interop_threads",
        ):
            _check_int(name, getattr(self, name), minimum=1)
        for name in ("learning_starts", "random_steps", "seed", "critic_group_size"):
            _check_int(name, getattr(self, name), minimum=0)
        if self.critic_subset > self.num_critics:
            raise ValueError(f"critic_subset ({self.critic_subset}) must be <= num_critics ({self.num_critics})")
        _check_range("gamma", self.gamma, 0.0, 1.0, high_open=True)
        _check_range("tau", self.tau, 0.0, 1.0, low_open=True)
        _check_range("demo_fraction", self.demo_fraction, 0.0, 1.0)
        for name in ("actor_lr", "critic_lr", "temperature_lr", "init_temperature", "obs_norm_min_std"):
            _check_range(name, getattr(self, name), 0.0, math.inf, low_open=True, high_open=True)
        if self.target_entropy is not None:
            _check_range("target_entropy", self.target_entropy, -math.inf, math.inf, low_open=True, high_open=True)
        if not (self.device == "auto" or self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"device must be 'auto', 'cpu' or 'cuda[:N]', got {self.device!r}")

    def resolved_target_entropy(self, act_dim: int) -> float:
        """``target_entropy``, or −act_dim/2 when it is None."""
        return -act_dim / 2.0 if self.target_entropy is None else float(self.target_entropy)

    def resolved_group_size(self, device: torch.device) -> int | None:
        """Members per critic group on ``device`` (None: one group of all members)."""
        if self.critic_group_size > 0:
            return self.critic_group_size
        return None if device.type == "cuda" else CPU_CRITIC_GROUP_SIZE

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict (tuples become lists) for YAML/JSON and ROS parameters."""
        out = asdict(self)
        out["hidden_dims"] = list(self.hidden_dims)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RLPDConfig:
        """Inverse of :meth:`to_dict`; an unknown key is a ValueError naming it (never silently dropped)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown RLPDConfig field(s): {', '.join(unknown)}")
        return cls(**values)


def resolve_device(device: str) -> torch.device:
    """``torch.device`` for a config's ``device``: "auto" picks CUDA when available, else CPU."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_range(
    name: str, value: Any, low: float, high: float, low_open: bool = False, high_open: bool = False
) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or math.isnan(value):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    below = value <= low if low_open else value < low
    above = value >= high if high_open else value > high
    if below or above:
        lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
        raise ValueError(f"{name} must be in {lo}{low}, {high}{hi}, got {value!r}")


def apply_threads(num_threads: int, num_interop_threads: int) -> None:
    """Set torch's intra-op and inter-op thread counts for this process, explicitly.

    TRAP: ``torch.set_num_interop_threads`` may be called only once per process and only before any
    inter-op work has started; a second call with another value raises RuntimeError. So it is set
    only when it differs, and a refusal is turned into a warning naming the count in force (the
    intra-op count, which is what the update's matmuls use, is always set).
    """
    torch.set_num_threads(int(num_threads))
    if torch.get_num_interop_threads() != num_interop_threads:
        try:
            torch.set_num_interop_threads(int(num_interop_threads))
        except RuntimeError:
            warnings.warn(
                f"torch inter-op threads already fixed at {torch.get_num_interop_threads()} in this process; "
                f"num_interop_threads={num_interop_threads} not applied",
                RuntimeWarning,
                stacklevel=2,
            )
