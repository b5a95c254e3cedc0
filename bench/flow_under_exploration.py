"""Does the flow stay still when the objects do? RL's exploring arm, replayed, against the sim's truth.

RLPD explores by moving the arm over, past and in front of the objects, which scripted demos never
do; where the flow moves an object the sim did not move, the learned potential pays for it and the
policy learns to do that instead of the task (box_open, session 16: a handle "pulled" 10–18 cm in
the flow while it never moved). This bench replays recorded learner episodes — the seed and actions
of ``bench/rl_sim.py --trace`` episodes, by default the ones kept in the tests
(``tests/unit/flow/data/box_open_exploration.json``) — through the sim and the Flow-Generator
(:func:`flora.rl.episode_replay.replay_episode`), and reports per episode and RoI how far its carried
centre moved from the first frame beyond how far the sim's keypoint of the same name moved ("false
motion"). The same episodes run twice in the same run: with the current ``FlowConfig`` and with a
baseline (default: the colour-ownership and voter-share gates off, ``colour_ownership=0
centre_min_voters=0``; generator version 10's other change, re-anchoring returning points, has no
switch).

Run: ``MUJOCO_GL=egl .venv/bin/python bench/flow_under_exploration.py [--trace T.jsonl --seeds 3 4]
--out bench/results/flow_under_exploration.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from flora.eval.results import write_json
from flora.flow.generator import FlowConfig
from flora.flow.sim_support import reference_spec_from_sim
from flora.rl.episode_replay import replay_episode

ROOT = Path(__file__).resolve().parents[1]
KEPT = ROOT / "tests" / "unit" / "flow" / "data" / "box_open_exploration.json"


def episodes_from_trace(path: Path, seeds: Sequence[int], phase: str = "train") -> list[dict[str, Any]]:
    """{seed, actions} of the trace's ``phase`` episodes with these seeds (all of them when ``seeds`` is empty)."""
    out: dict[int, list[list[float]]] = {}
    with path.open(encoding="utf-8") as f:
        for line in f:
            row = json.loads(line)
            if row["phase"] != phase or (seeds and row["seed"] not in seeds):
                continue
            if row["t"] == 0:
                out[row["seed"]] = []
            else:
                out[row["seed"]].append(row["action"])
    return [{"seed": s, "actions": a} for s, a in out.items()]


def false_motion(task: str, variant: str, episode: dict[str, Any], spec, config: FlowConfig,
                 image_size: int) -> dict[str, dict[str, float]]:
    """Per RoI with a same-named sim keypoint: the largest carried-centre and true motion since t = 0, metres."""
    replayed = replay_episode(task, variant, episode["seed"], episode["actions"], spec, config, image_size)
    out = {}
    for name in replayed.flows[0].names:
        if name not in replayed.keypoints[0]:
            continue
        c0, k0 = replayed.flows[0].centre(name), replayed.keypoints[0][name]
        flow = max((float(np.linalg.norm(f.centre(name) - c0)) for f in replayed.flows
                    if c0 is not None and f.centre(name) is not None), default=0.0)
        true = max(float(np.linalg.norm(k[name] - k0)) for k in replayed.keypoints)
        out[name] = {"flow": flow, "true": true, "false_motion": max(flow - true, 0.0)}
    return out


def parse_config(items: Sequence[str]) -> FlowConfig:
    import yaml

    fields = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{item!r}: expected FIELD=VALUE")
        fields[name.strip()] = yaml.safe_load(value)
    return replace(FlowConfig(), **fields)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=Path, default=KEPT, help=f"a JSON of kept episodes (default {KEPT.name})")
    p.add_argument("--trace", type=Path, default=None, help="take the episodes from a bench/rl_sim.py trace instead")
    p.add_argument("--seeds", type=int, nargs="*", default=[], help="with --trace: these episodes (default all)")
    p.add_argument("--task", default=None, help="with --trace: its task (default box_open)")
    p.add_argument("--baseline", nargs="*", default=["colour_ownership=0", "centre_min_voters=0"],
                   metavar="FIELD=VALUE", help="FlowConfig fields of the baseline run")
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.trace is not None:
        task, variant, episodes = args.task or "box_open", "default", episodes_from_trace(args.trace, args.seeds)
    else:
        doc = json.loads(args.episodes.read_text())
        task, variant, episodes = doc["task"], doc["variant"], doc["episodes"]
    if not episodes:
        print("no episodes to replay", file=sys.stderr)
        return 1
    spec = reference_spec_from_sim(task, args.image_size)
    configs = {"current": FlowConfig(), "baseline": parse_config(args.baseline)}
    started = time.monotonic()
    results: dict[str, list[dict[str, Any]]] = {k: [] for k in configs}
    for episode in episodes:
        for label, config in configs.items():
            results[label].append({"seed": episode["seed"],
                                   "rois": false_motion(task, variant, episode, spec, config, args.image_size)})
    names = list(results["current"][0]["rois"])
    print(f"{task}/{variant}: {len(episodes)} replayed learner episodes; false motion = carried centre's largest "
          f"motion since t = 0 beyond the sim's, cm (current / baseline {' '.join(args.baseline)})")
    print(f"{'seed':>6}  " + "  ".join(f"{n + ' flow / true / false':>34}" for n in names))
    for cur, base in zip(results["current"], results["baseline"], strict=True):
        cells = [f"{100 * cur['rois'][n]['flow']:5.1f} / {100 * cur['rois'][n]['true']:4.1f} / "
                 f"{100 * cur['rois'][n]['false_motion']:4.1f} ({100 * base['rois'][n]['false_motion']:4.1f})"
                 for n in names]
        print(f"{cur['seed']:>6}  " + "  ".join(f"{c:>34}" for c in cells))
    summary = {label: {n: {"mean_false_motion_m": float(np.mean([r["rois"][n]["false_motion"] for r in rows])),
                           "max_false_motion_m": float(np.max([r["rois"][n]["false_motion"] for r in rows]))}
                       for n in names} for label, rows in results.items()}
    for n in names:
        print(f"{n}: mean / max false motion {100 * summary['current'][n]['mean_false_motion_m']:.1f} / "
              f"{100 * summary['current'][n]['max_false_motion_m']:.1f} cm (baseline "
              f"{100 * summary['baseline'][n]['mean_false_motion_m']:.1f} / "
              f"{100 * summary['baseline'][n]['max_false_motion_m']:.1f})")
    print(f"({time.monotonic() - started:.0f} s)")
    if args.out is not None:
        write_json(args.out, {"task": task, "variant": variant, "image_size": args.image_size,
                              "baseline": args.baseline, "episodes": results, "summary": summary,
                              "command": " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])])})
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
