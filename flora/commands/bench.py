"""``flora bench``: reward-quality benchmarks; ``flora bench metaworld`` is the paper's Table I protocol.

``flora bench metaworld --tasks lever-pull,drawer-open --variants id,viewpoint --out results.json``
learns a reward per task from 5 scripted Meta-World demos and scores it, beside a neural-potential
ablation, a pixel progress CNN and Meta-World's dense reward, on fresh successful, partial and
random trajectories of every variant (see :mod:`flora.eval.metaworld_bench`). ``--quick`` runs one
task, ``id`` only, with few short trajectories (CI).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _csv(value: str) -> tuple[str, ...]:
    items = tuple(v.strip() for v in value.split(",") if v.strip())
    if not items:
        raise argparse.ArgumentTypeError("give a comma-separated list")
    return items


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="reward-quality benchmarks (Meta-World, paper Table I)",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="bench", required=True, metavar="BENCH")
    mw = sub.add_parser("metaworld", help="the paper's Table I protocol on Meta-World v3",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mw.add_argument("--tasks", type=_csv, default=None,
                    help="comma-separated Meta-World v3 tasks with a spec in flora/eval/metaworld_tasks/, or spec "
                    "YAML paths (default: button-press-topdown,drawer-open,lever-pull,peg-insert-side)")
    mw.add_argument("--variants", type=_csv, default=None, help="comma-separated: id,position,viewpoint,object")
    mw.add_argument("--models", type=_csv, default=None, help="comma-separated: flora,neural,pixel,dense (all)")
    mw.add_argument("--out", type=Path, default=Path("bench/results/metaworld.json"),
                    help="JSON result; the markdown table goes beside it (.md), curve plots too")
    mw.add_argument("--cache-dir", type=Path, default=None,
                    help="frames, flows and artifacts (default bench/results/metaworld_cache[_quick])")
    mw.add_argument("--quick", action="store_true", help="one task, id only, few short trajectories, small budget")
    mw.add_argument("--per-set", type=int, default=None, help="trajectories per D_test / D_PS / D_random (10)")
    mw.add_argument("--seed", type=int, default=0, help="seed of learning (split, proposer, BO, networks)")
    mw.add_argument("--relearn", action="store_true",
                    help="learn every reward again even if a cached artifact exists (after a change to the learner)")
    mw.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import sys

    from flora.eval.metaworld_bench import BenchConfig, main_run

    try:
        if args.quick:
            cfg = BenchConfig.quick(args.tasks or ("lever-pull",), args.cache_dir)
            if args.variants:
                cfg = dataclasses.replace(cfg, variants=args.variants)
        else:
            cfg = BenchConfig(cache_dir=args.cache_dir or BenchConfig.cache_dir)
            if args.tasks:
                cfg = dataclasses.replace(cfg, tasks=args.tasks)
            if args.variants:
                cfg = dataclasses.replace(cfg, variants=args.variants)
        if args.models:
            cfg = dataclasses.replace(cfg, models=args.models)
        if args.per_set:
            cfg = dataclasses.replace(cfg, per_set=args.per_set)
        cfg = dataclasses.replace(cfg, seed=args.seed, relearn=args.relearn)
    except ValueError as exc:
        print(f"flora bench metaworld: {exc}", file=sys.stderr)
        return 2
    return main_run(cfg, args.out)
