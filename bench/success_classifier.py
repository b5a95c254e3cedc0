"""How far a success classifier trained on 5 demos can be trusted: per variant, on new rollouts.

The classifier is ``flora success train``'s (:mod:`flora.learning.success_classifier`) on the task's
5 scripted default demos. Each variant's test set is the reward-quality bench's (the same seeds,
recordings shared through ``--cache``): 10 successful scripted rollouts, 10 noisy ones, 10 random
ones. A rollout counts as successful by its recorded success (noisy ones sometimes succeed). Per
variant: successes declared within ``--tolerance`` frames of the recorded success, declared early
(before it), declared late, never declared; failed rollouts declared successful (false positives).
On the robot a false positive ends an episode with R = 1 for a failure, a miss ends a success with
none: the sparse reward the paper's real-robot "Sparse" baseline gets.

    MUJOCO_GL=egl nice -n 5 .venv/bin/python bench/success_classifier.py --task box_open
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from flora.eval.results import write_json
from flora.learning.success_classifier import (
    SuccessClassifierConfig,
    first_declared,
    frames_from_bags,
    train_success_classifier,
)
from flora.sim.record import record_cached

VARIANTS = ("default", "position1", "position2", "view1", "object1", "object2")
SETS = (("success", "scripted"), ("noisy", "noisy"), ("random", "random"))


def judge(declared: int | None, recorded: int | None, tolerance: int) -> str:
    """One rollout's outcome: within / early / late / missed for a success, false_positive / correct otherwise."""
    if recorded is None:
        return "correct" if declared is None else "false_positive"
    if declared is None:
        return "missed"
    if declared < recorded - tolerance:
        return "early"
    return "late" if declared > recorded + tolerance else "within"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="box_open")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS))
    parser.add_argument("--demos", type=int, default=5)
    parser.add_argument("--test-seed", type=int, default=100)
    parser.add_argument("--per-set", type=int, default=10)
    parser.add_argument("--tolerance", type=int, default=2,
                        help="frames from the recorded success that count as on time (default 2)")
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", type=Path, default=Path("bench/results/reward_quality_cache"),
                        help="recordings, shared with bench/reward_quality.py")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    out = args.out or Path(f"bench/results/success_classifier_{args.task}.json")
    cache = args.cache / f"{args.task}_{args.image_size}"
    envs: dict = {}
    t0 = time.perf_counter()
    demos = [record_cached(args.task, "default", "scripted", s, cache / "demos", args.image_size, envs)
             for s in range(args.demos)]
    config = SuccessClassifierConfig(seed=args.seed)
    t_train = time.perf_counter()
    model = train_success_classifier(frames_from_bags(demos, config.margin_steps), config)
    train_s = time.perf_counter() - t_train
    result: dict[str, Any] = {"task": args.task, "demos": [d.name for d in demos], "config": asdict(config),
                              "training_seconds": round(train_s, 1), "report": model.report,
                              "tolerance_frames": args.tolerance, "variants": {}}
    print(f"trained on {len(demos)} demos in {train_s:.0f} s: positive recall {model.report['positive_recall']:.2f}, "
          f"negative accuracy {model.report['negative_accuracy']:.2f} on them")
    print(f"\n{'variant':10s} {'successes':>9s} {'within':>6s} {'early':>5s} {'late':>4s} {'missed':>6s}   "
          f"{'failures':>8s} {'false +':>7s}")
    for variant in args.variants:
        rows = []
        for name, policy in SETS:
            for seed in range(args.test_seed, args.test_seed + args.per_set):
                bag = record_cached(args.task, variant, policy, seed, cache / variant, args.image_size, envs)
                data = frames_from_bags([bag], 0)
                recorded = np.flatnonzero(data.labels[0] == 1)
                declared = first_declared(model.scores(data.frames[0]), config.threshold)
                first = int(recorded[0]) if len(recorded) else None
                rows.append({"set": name, "seed": seed, "recorded_success": first, "declared": declared,
                             "outcome": judge(declared, first, args.tolerance)})
        counts = {k: sum(r["outcome"] == k for r in rows)
                  for k in ("within", "early", "late", "missed", "false_positive", "correct")}
        successes = sum(r["recorded_success"] is not None for r in rows)
        failures = len(rows) - successes
        result["variants"][variant] = {"successes": successes, "failures": failures, **counts, "rollouts": rows}
        print(f"{variant:10s} {successes:9d} {counts['within']:6d} {counts['early']:5d} {counts['late']:4d} "
              f"{counts['missed']:6d}   {failures:8d} {counts['false_positive']:7d}")
    result["seconds"] = round(time.perf_counter() - t0, 1)
    write_json(out, result)
    print(f"\nwrote {out} ({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
