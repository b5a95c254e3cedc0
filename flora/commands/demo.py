"""``flora demo``: the main job on the simulated arm — demos, reward learning, RLPD, a report.

The job is a sequence of stages. Each stage runs when the code it needs exists in this checkout
and says plainly when it does not; nothing is simulated or faked to fill a gap.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="run the main job on the simulated arm (demos → reward → RLPD → report)",
        description=__doc__,
    )
    parser.add_argument("--task", default="box_open", help="simulated task (default: box_open)")
    parser.add_argument("--demos", type=int, default=5, help="scripted demonstrations to record (default: 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first demonstration (default: 0)")
    parser.add_argument("--minutes", type=float, default=None, help="bound on RLPD training wall-clock time")
    parser.add_argument("--quick", action="store_true", help="a first look that finishes within 5 minutes")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default: runs/demo-<time>)")
    parser.set_defaults(run=run)


@dataclass(frozen=True)
class Stage:
    name: str
    needs: str  # the module the stage runs on
    run: Callable[[argparse.Namespace, Path], str]

    def available(self) -> bool:
        try:
            return importlib.util.find_spec(self.needs) is not None
        except ModuleNotFoundError:
            return False


def _record_demos(args: argparse.Namespace, run_dir: Path) -> str:
    from flora.sim.record import record_episodes

    out = run_dir / "demos"
    summary = record_episodes(task=args.task, variant="default", episodes=args.demos, seed=args.seed,
                              out_dir=out, policy="scripted")
    return f"{summary.successes}/{summary.episodes} scripted demos succeeded → {out}"


STAGES = (Stage("record demonstrations", "flora.sim.record", _record_demos),)
# The rest of the main job, not in this checkout yet; listed so the output says what is missing.
STILL_TO_COME = ("learn the reward offline", "train RLPD on the node graph", "success-rate table and plots")


def run(args: argparse.Namespace) -> int:
    run_dir = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    print(f"flora demo: task {args.task}, run directory {run_dir}")
    for index, stage in enumerate(STAGES, start=1):
        prefix = f"[{index}/{len(STAGES)}] {stage.name}"
        if not stage.available():
            print(f"{prefix}: not built yet in this checkout ({stage.needs} is missing); stopping here.")
            break
        print(f"{prefix} ...", flush=True)
        print(f"  {stage.run(args, run_dir)}")
    print("not built yet, so not run: " + "; ".join(STILL_TO_COME))
    return 0
