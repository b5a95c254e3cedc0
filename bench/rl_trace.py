"""Did the policy earn its reward? One line per episode of a ``bench/rl_sim.py --trace`` file.

Per episode: its return, success, the highest stage and milestone the learned potential reached and
its highest potential, beside the sim's true progress; and per RoI, how far the flow's carried centre
moved from its first frame against how far the sim's keypoint of the same name truly moved (where the
task has one: box_open's ``handle``). An episode whose potential is high while the true progress is
low, or whose RoI moved in the flow and not in the sim, is one where the policy was paid for something
other than the task: it is flagged ``!``.

Run: ``python bench/rl_trace.py bench/results/trace.jsonl [--phase train|eval] [--flagged]``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

FALSE_MOTION_M = 0.03  # the flow's own tracking error is 0.5-1.5 cm (bench/flow_accuracy.py)
HIGH_POTENTIAL_GAP = 0.3  # potential / φ_max above the true progress by this much


def episodes(path: Path) -> Iterator[list[dict[str, Any]]]:
    """The trace's episodes in order (an episode starts at each frame with t = 0)."""
    current: list[dict[str, Any]] = []
    with path.open(encoding="utf-8") as f:
        for line in f:
            row = json.loads(line)
            if row["t"] == 0 and current:
                yield current
                current = []
            current.append(row)
    if current:
        yield current


def summarise(rows: Sequence[dict[str, Any]], phi_max: float = 1.0) -> dict[str, Any]:
    first = rows[0]
    moved = {}
    for name, c0 in first["centres"].items():
        flow = max(float(np.linalg.norm(np.subtract(r["centres"][name], c0))) for r in rows)
        true = None
        if name in first["keypoints"]:
            k0 = first["keypoints"][name]
            true = max(float(np.linalg.norm(np.subtract(r["keypoints"][name], k0))) for r in rows)
        moved[name] = (flow, true)
    potential = max(float(r.get("potential", 0.0)) for r in rows)
    progress = max(float(r["gt_progress"]) for r in rows)
    false_motion = [n for n, (f, t) in moved.items() if t is not None and f - t > FALSE_MOTION_M]
    return {"phase": first["phase"], "seed": first["seed"], "steps": len(rows) - 1,
            "return": sum(float(r["reward"]) for r in rows), "success": any(r["success"] for r in rows),
            "stage": max(int(r.get("stage", 0)) for r in rows), "milestone": int(rows[-1].get("milestone", 0)),
            "potential": potential, "progress": progress, "moved": moved, "false_motion": false_motion,
            "flagged": bool(false_motion) or potential / phi_max - progress > HIGH_POTENTIAL_GAP}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("trace", type=Path, help="a bench/rl_sim.py --trace file (JSON lines)")
    p.add_argument("--phase", choices=("train", "eval"), default=None, help="only training or evaluation episodes")
    p.add_argument("--flagged", action="store_true", help="only the episodes flagged !")
    p.add_argument("--phi-max", type=float, default=1.0, help="the artifact's φ_max (default 1)")
    args = p.parse_args(argv)
    rows = [summarise(e, args.phi_max) for e in episodes(args.trace)]
    rows = [r for r in rows if args.phase in (None, r["phase"])]
    names = list(rows[0]["moved"]) if rows else []
    print(f"{'':1} {'phase':5} {'seed':>6} {'steps':>5} {'return':>7} {'succ':>4} {'stage':>5} {'m':>2} "
          f"{'φ max':>6} {'true':>5}  " + "  ".join(f"{n + ' flow/true cm':>22}" for n in names))
    for r in rows:
        if args.flagged and not r["flagged"]:
            continue
        moved = "  ".join(f"{100 * f:>10.1f} / " + (f"{100 * t:<9.1f}" if t is not None else f"{'-':<9}")
                          for f, t in r["moved"].values())
        print(f"{'!' if r['flagged'] else ' '} {r['phase']:5} {r['seed']:>6} {r['steps']:>5} {r['return']:>7.3f} "
              f"{int(r['success']):>4} {r['stage']:>5} {r['milestone']:>2} {r['potential']:>6.2f} "
              f"{r['progress']:>5.2f}  {moved}")
    flagged = sum(r["flagged"] for r in rows)
    print(f"{len(rows)} episodes, {sum(r['success'] for r in rows)} successful, {flagged} flagged "
          f"(an RoI moved {100 * FALSE_MOTION_M:.0f} cm more in the flow than in the sim, or φ/φ_max exceeded the "
          f"true progress by {HIGH_POTENTIAL_GAP})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
