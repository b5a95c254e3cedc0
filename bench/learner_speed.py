"""Learner throughput: the batched RLPD ensemble update against a plain per-critic loop, same run.

    .venv/bin/python bench/learner_speed.py --seconds 3 --threads 1 2 --out bench/results/learner_speed.json

What is measured (shapes as in NOTES.md: LayerNorm MLPs 256×256, obs 32, act 4, batch 256, 10 critics):

- ``critic updates/s``: one critic update = next action from the actor, TD target from the min over
  a random ``critic_subset`` (3; RLPD's 2 until session 18) of the 10 target critics, one gradient step
  of all 10 critics (fused Adam), Polyak target update. This is the unit the UTD ratio counts.
- ``actor ms``: one actor + temperature update (through all 10 critics, frozen).
- ``SAC updates/s``: critic + actor + temperature, i.e. one UTD=1 update (the unit of the
  ~15–17/s measured for a plain torch loop and for SERL's JAX learner on these cores).
- ``UTD @10Hz``: the largest UTD a real-time 10 Hz loop sustains when the learner takes its updates
  between control steps, every step::

      utd_max = floor((0.1 s − t_actor − t_act) / t_critic)

  where one control period of 0.1 s must hold ``utd`` critic updates, one actor + temperature
  update and one ``act()`` (policy inference), all on the learner's threads. It ignores the
  perception nodes' CPU use, so treat it as an upper bound on a machine that runs them too.

The baseline (:class:`LoopLearner`) is an honest straightforward implementation: 10 separate
``nn.Sequential`` critics, each with its own forward and backward, the target subset looped over
critic by critic, one fused Adam for all critic parameters (the same optimiser as the ensemble,
so only the network layout differs). The actor is the same module in both.

The machine may be shared with other processes: the two implementations are measured alternately
within the same run (``--rounds``), and the ratio between them is the number to trust.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from flora.eval.results import write_json
from flora.rl.config import CPU_CRITIC_GROUP_SIZE, RLPDConfig, apply_threads
from flora.rl.networks import TanhGaussianActor
from flora.rl.rlpd import RLPDAgent, polyak_update

SERL_JAX_UPDATES_PER_S = 17.0
"""SERL's JAX learner, 10 critics, batch 256, measured on these cores (the issue); not re-measured here."""


class LoopLearner:
    """The straightforward baseline: a Python list of E critics, each its own ``nn.Sequential``.

    ``fused=False`` is ``torch.optim.Adam``'s default, what a straightforward implementation gets
    (on CPU: a Python loop over the parameter tensors); ``fused=True`` is the fused kernel the agent uses.
    """

    def __init__(self, obs_dim: int, act_dim: int, config: RLPDConfig, fused: bool) -> None:
        self.config = config
        torch.manual_seed(config.seed)
        self.actor = TanhGaussianActor(obs_dim, act_dim, config.hidden_dims)
        self.critics = nn.ModuleList(self._critic(obs_dim + act_dim) for _ in range(config.num_critics))
        self.targets = copy.deepcopy(self.critics).requires_grad_(False)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        opt = {"fused": True} if fused else {}
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.critic_lr, **opt)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr, **opt)
        self.temperature_optimizer = torch.optim.Adam([self.log_temperature], lr=config.temperature_lr, **opt)
        self.target_entropy = config.resolved_target_entropy(act_dim)

    def _critic(self, in_dim: int) -> nn.Sequential:
        layers: list[nn.Module] = []
        for width in self.config.hidden_dims:
            layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU()]
            in_dim = width
        return nn.Sequential(*layers, nn.Linear(in_dim, 1))

    def update_critic(self, mb: dict[str, torch.Tensor]) -> None:
        cfg = self.config
        with torch.no_grad():
            next_action, _ = self.actor(mb["next_obs"])
            x_next = torch.cat([mb["next_obs"], next_action], -1)
            subset = torch.randperm(cfg.num_critics)[: cfg.critic_subset].tolist()
            next_q = torch.stack([self.targets[i](x_next).squeeze(-1) for i in subset]).min(0).values
            target = mb["reward"] + cfg.gamma * (1.0 - mb["terminated"]) * next_q
        x = torch.cat([mb["obs"], mb["action"]], -1)
        self.critic_optimizer.zero_grad(set_to_none=True)
        for critic in self.critics:  # each critic: its own forward and backward
            loss = F.mse_loss(critic(x).squeeze(-1), target) / cfg.num_critics
            loss.backward()
        self.critic_optimizer.step()
        polyak_update(self.targets.parameters(), self.critics.parameters(), cfg.tau)

    def update_actor_and_temperature(self, obs: torch.Tensor) -> None:
        alpha = self.log_temperature.detach().exp()
        self.critics.requires_grad_(False)
        action, log_prob = self.actor(obs)
        x = torch.cat([obs, action], -1)
        q = torch.stack([critic(x).squeeze(-1) for critic in self.critics]).mean(0)
        self.critics.requires_grad_(True)
        actor_loss = (alpha * log_prob - q).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_optimizer.step()
        temperature_loss = self.log_temperature.exp() * (-log_prob.detach().mean() - self.target_entropy)
        self.temperature_optimizer.zero_grad(set_to_none=True)
        temperature_loss.backward()
        self.temperature_optimizer.step()

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs)[0]


def _rate(fn: Callable[[], object], seconds: float, warmup: int = 3) -> float:
    """Calls per second of ``fn`` over about ``seconds`` of wall time, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or n < 3:
        fn()
        n += 1
    return n / elapsed


def _measure(learner: RLPDAgent | LoopLearner, minibatch: dict[str, torch.Tensor], seconds: float) -> dict:
    obs1 = minibatch["obs"][:1]
    critic_rate = _rate(lambda: learner.update_critic(minibatch), seconds)
    actor_rate = _rate(lambda: learner.update_actor_and_temperature(minibatch["obs"]), seconds / 2)
    with torch.no_grad():
        act_rate = _rate(lambda: learner.actor(obs1), min(0.5, seconds / 4))
    t_c, t_a, t_act = 1 / critic_rate, 1 / actor_rate, 1 / act_rate
    return {
        "critic_updates_per_s": critic_rate,
        "actor_update_ms": 1e3 * t_a,
        "act_ms": 1e3 * t_act,
        "sac_updates_per_s": 1 / (t_c + t_a),
        "utd_at_10hz": max(0, math.floor((0.1 - t_a - t_act) / t_c)),
    }


def run(args: argparse.Namespace) -> dict:
    subset = min(RLPDConfig.critic_subset, args.critics) if args.critic_subset is None else args.critic_subset
    config = RLPDConfig(num_critics=args.critics, critic_subset=subset, batch_size=args.batch_size, device="cpu")
    apply_threads(args.threads[0], 1)
    gen = torch.Generator().manual_seed(0)
    b, o, a = args.batch_size, args.obs_dim, args.act_dim
    minibatch = {
        "obs": torch.randn(b, o, generator=gen),
        "action": torch.rand(b, a, generator=gen) * 2 - 1,
        "reward": torch.randn(b, generator=gen),
        "next_obs": torch.randn(b, o, generator=gen),
        "terminated": (torch.rand(b, generator=gen) < 0.05).float(),
    }
    learners: dict[str, RLPDAgent | LoopLearner] = {
        "loop": LoopLearner(o, a, config, fused=False),
        "loop+fused": LoopLearner(o, a, config, fused=True),
    }
    for g in args.group_sizes:
        learners[f"ens-g{g}"] = RLPDAgent(o, a, dataclasses.replace(config, critic_group_size=g))
    load_before = os.getloadavg()
    cases = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        rounds: dict[str, list[dict]] = {name: [] for name in learners}
        for _ in range(args.rounds):  # alternate, so a change in machine load hits every implementation alike
            for name, learner in learners.items():
                rounds[name].append(_measure(learner, minibatch, args.seconds))
        for name, results in rounds.items():
            case: dict = {"impl": name, "threads": threads}
            for key in results[0]:
                case[key] = statistics.median(r[key] for r in results)
            case["utd_at_10hz"] = int(case["utd_at_10hz"])
            # ratios paired round by round (same moment, same load), then the median over rounds
            for base, suffix in (("loop", "loop"), ("loop+fused", "loop_fused")):
                for key in ("critic_updates_per_s", "sac_updates_per_s"):
                    pairs = zip(results, rounds[base], strict=True)
                    case[f"{key.split('_')[0]}_speedup_vs_{suffix}"] = statistics.median(
                        r[key] / b[key] for r, b in pairs
                    )
            case["critic_vs_serl_jax"] = case["critic_updates_per_s"] / SERL_JAX_UPDATES_PER_S
            case["sac_vs_serl_jax"] = case["sac_updates_per_s"] / SERL_JAX_UPDATES_PER_S
            case["per_round"] = results
            cases.append(case)
    return {
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "shapes": {"batch": b, "obs_dim": o, "act_dim": a, "hidden": list(config.hidden_dims), "critics": args.critics,
                   "critic_subset": config.critic_subset},
        "machine": {
            "cpu": _cpu_model(),
            "cores": os.cpu_count(),
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
            "shared": "other processes may run on these cores; compare ratios measured in the same run",
        },
        "torch": torch.__version__,
        "python": platform.python_version(),
        "seconds_per_measurement": args.seconds,
        "rounds": args.rounds,
        "serl_jax_reference_updates_per_s": SERL_JAX_UPDATES_PER_S,
        "cases": cases,
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def print_table(result: dict) -> None:
    head = (
        f"{'impl':<11} {'thr':>3} {'critic upd/s':>12} {'×loop':>6} {'×loop+f':>7} {'×SERL':>6} {'actor ms':>8} "
        f"{'act ms':>6} {'SAC upd/s':>9} {'×loop':>6} {'UTD@10Hz':>8}"
    )
    print(head)
    print("-" * len(head))
    for c in result["cases"]:
        print(
            f"{c['impl']:<11} {c['threads']:>3} {c['critic_updates_per_s']:>12.1f} {c['critic_speedup_vs_loop']:>6.2f} "
            f"{c['critic_speedup_vs_loop_fused']:>7.2f} {c['critic_vs_serl_jax']:>6.2f} {c['actor_update_ms']:>8.1f} "
            f"{c['act_ms']:>6.2f} {c['sac_updates_per_s']:>9.1f} {c['sac_speedup_vs_loop']:>6.2f} "
            f"{c['utd_at_10hz']:>8d}"
        )
    m = result["machine"]
    load = f"load {m['loadavg_before'][0]:.2f} → {m['loadavg_after'][0]:.2f}"
    print(f"\n{m['cpu']}, {m['cores']} cores, {load} ({m['shared']})")
    print(f"×SERL: against the {result['serl_jax_reference_updates_per_s']:.0f} updates/s of SERL's JAX learner here")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="wall time of each critic-update measurement")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds per implementation (median)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch intra-op thread counts")
    parser.add_argument(
        "--group-sizes",
        type=int,
        nargs="+",
        default=[CPU_CRITIC_GROUP_SIZE, 10],
        help="critics per batched group of the ensemble variants (10 = all ten in one batched matmul)",
    )
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--critics", type=int, default=10)
    parser.add_argument("--critic-subset", type=int, default=None,
                        help="target critics in the TD target's min (default: RLPDConfig's, at most --critics)")
    parser.add_argument("--obs-dim", type=int, default=32)
    parser.add_argument("--act-dim", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    result = run(args)
    print_table(result)
    if args.out is not None:
        write_json(args.out, result, indent=2)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
