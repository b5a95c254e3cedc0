"""Scripted success rates per task and variant: ``python -m flora.sim.rates [--seeds 20]``.

The acceptance numbers of the sim tasks (>= 95% of 20 seeds of every variant); physics only by
default, since rendering does not change the physics.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from flora.eval.results import write_json
from flora.sim import TASKS, VARIANTS, SimConfig, make_env
from flora.sim.scripted import make_policy, rollout


def success_rates(
    tasks: Sequence[str], variants: Sequence[str], seeds: Sequence[int], render: bool = False
) -> dict[str, dict[str, dict[str, Any]]]:
    """Scripted success per task and variant over ``seeds`` (physics only unless ``render``)."""
    config = SimConfig(render_rgb=render, render_depth=render)
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for task in tasks:
        env = make_env(task, variants[0], config=config)
        policy = make_policy("scripted", env, seed=0)
        table[task] = {}
        for variant in variants:
            results = [rollout(env, policy, seed, variant) for seed in seeds]
            table[task][variant] = {
                "success_rate": float(np.mean([r["success"] for r in results])),
                "failed_seeds": [s for s, r in zip(seeds, results, strict=True) if not r["success"]],
                "mean_steps": float(np.mean([r["steps"] for r in results])),
            }
        env.close()
    return table


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Scripted success rates of the sim tasks.")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per task and variant")
    parser.add_argument("--render", action="store_true", help="render images too (slower, same physics)")
    parser.add_argument("--out", help="write the table as JSON here")
    args = parser.parse_args(argv)
    table = success_rates(args.tasks, args.variants, list(range(args.seeds)), args.render)
    print(f"{'task':<14}{'variant':<11}{'success':>9}{'steps':>8}  failed seeds")
    for task, rows in table.items():
        for variant, row in rows.items():
            print(f"{task:<14}{variant:<11}{row['success_rate']:>9.2f}{row['mean_steps']:>8.1f}  {row['failed_seeds']}")
    if args.out:
        write_json(args.out, table, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
