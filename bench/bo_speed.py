"""Speed of the BO inner loop (`flora.learning.bo.maximize_ucb`) by torch thread count, same run.

    .venv/bin/python bench/bo_speed.py --threads 1 2 --out bench/results/bo_speed.json

One search = what `flora learn` runs per candidate program: a 16-evaluation GP-UCB search (the
warm start, 3 Sobol points, then a GP refit and an acquisition optimisation per evaluation) over a
6-dimensional θ (box_open's programs have 6 parameters). The objective is a cheap fixed
multimodal function, so the figure is the BO machinery alone; `flora learn` adds J's evaluations.
The thread counts are measured alternately within the same run (``--rounds``) on the same seeds,
and the ratio to the slowest is the number to trust: these machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from flora.eval.results import write_json
from flora.learning.bo import BOConfig, maximize_ucb


def objective(x: np.ndarray) -> float:
    """A smooth bowl with ripples: several local optima, like J over a program's thresholds."""
    return -float(np.sum((x - 0.3) ** 2)) + 0.1 * float(np.sin(10 * x).sum())


def one_search(threads: int, seed: int, dim: int, budget: int) -> tuple[float, np.ndarray]:
    config = BOConfig(budget=budget, seed=seed, threads=threads)
    t0 = time.perf_counter()
    result = maximize_ucb(objective, np.zeros(dim), np.ones(dim), np.full(dim, 0.5), config)
    return time.perf_counter() - t0, np.asarray(result.best_x)


def run(args: argparse.Namespace) -> dict:
    seconds: dict[int, list[float]] = {t: [] for t in args.threads}
    best: dict[int, list[list[float]]] = {t: [] for t in args.threads}
    for r in range(args.rounds):
        for t in args.threads:  # alternating: load changes hit every thread count alike
            s, x = one_search(t, seed=r, dim=args.dim, budget=args.budget)
            seconds[t].append(s)
            best[t].append(np.round(x, 9).tolist())
    slowest = max(statistics.median(v) for v in seconds.values())
    rows = [
        {
            "threads": t,
            "median_s": statistics.median(seconds[t]),
            "min_s": min(seconds[t]),
            "speedup_vs_slowest": slowest / statistics.median(seconds[t]),
            "same_theta_as_first": best[t] == best[args.threads[0]],
        }
        for t in args.threads
    ]
    return {
        "bench": "bo_speed",
        "dim": args.dim,
        "budget": args.budget,
        "rounds": args.rounds,
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "rows": rows,
        "seconds": {str(t): v for t, v in seconds.items()},
    }


def print_table(result: dict) -> None:
    print(f"GP-UCB search, {result['dim']}-D θ, {result['budget']} evaluations, {result['rounds']} rounds "
          f"(load {result['load_average'][0]:.1f} on {result['cpu_count']} CPUs)")
    print(f"{'threads':>7}  {'median s':>9}  {'min s':>7}  {'speed-up':>8}  same θ")
    for row in result["rows"]:
        print(f"{row['threads']:>7}  {row['median_s']:>9.2f}  {row['min_s']:>7.2f}  {row['speedup_vs_slowest']:>7.2f}x"
              f"  {'yes' if row['same_theta_as_first'] else 'NO'}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to compare")
    parser.add_argument("--rounds", type=int, default=3, help="searches per thread count (median)")
    parser.add_argument("--dim", type=int, default=6, help="dimensions of θ")
    parser.add_argument("--budget", type=int, default=16, help="evaluations per search (flora learn's --bo-budget)")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    if min(args.threads) < 1 or args.rounds < 1:
        parser.error("--threads and --rounds must be at least 1")
    result = run(args)
    print_table(result)
    if args.out is not None:
        write_json(args.out, result, indent=2)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
