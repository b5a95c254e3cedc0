"""Reward quality of ``flora learn`` on the simulated tasks (paper VI-A; the issue's acceptance).

Per task: record 5 scripted demonstrations (default variant, seeds from 0; a seed whose bag
``flora learn`` could not use is replaced by the next one and reported), learn a reward artifact
from them with the symbolic proposer (no LLM, heuristic labels unless ``--labels``), then, for every
variant, record fresh seeds (from ``--test-seed``, default 100): 10 *successful* scripted episodes
(scripted episodes that fail are dropped and the next seed tried), 10 *noisy* partial-success
episodes (``--policy noisy``) and 10 *random* ones. Flows come from the Flow-Generator with the
default variant's RoI spec (``flora roi from-sim``); where its relocation fails, the variant's own
reference spec is tried, then (an oracle, counted and reported) boxes from the sim's segmentation.
Every episode is scored by :func:`flora.reward.score_episode` — what the nodes run online.

Metrics (:mod:`flora.eval.metrics`):

* **process alignment**: Spearman ρ of the potential against time, per successful episode, mean;
* **reward rank**: Spearman ρ over the 30 episodes between the trajectory's score and its reference
  return. Primary (the paper's definition: the model's return against the dense ground-truth
  return): score = the trajectory's **potential summed over a fixed horizon**, reference = the
  sim's **ground-truth progress summed over the same horizon** — the horizon is the longest episode
  of the set, and an episode that ended on success is held in its final state to the horizon (as
  Meta-World's episodes run on after success), so a trajectory that succeeds sooner earns more. The
  held frames score what the potential node reports on that state held on (since session 13; before,
  the last value reported, in which the node's 3-frame causal median still hid a stage entered on the
  success frame: box_open's "opened" in 8 of 10 position2 successes). Also reported: final
  potential vs final progress (the first cut of this bench), max potential vs max progress, and the
  undiscounted shaped return vs max progress;
* **reward difference**: scores min-max normalised over the 30, mean over successful episodes
  minus mean over failed ones (success = the sim's success flag at any step), same score choice.

Recordings and flows are cached under ``--cache`` so a rerun only redoes what is missing.
Run: ``MUJOCO_GL=egl python bench/reward_quality.py --task box_open``
(writes ``bench/results/reward_quality_box_open.json``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from flora.eval.flow_cache import load_demo_npz, save_demo_npz
from flora.eval.metrics import process_alignment, reward_difference, reward_rank
from flora.eval.results import write_json
from flora.learning.config import LearnConfig
from flora.learning.dataset import DatasetError, Demo, DemoSet, load_demo
from flora.learning.task_spec import TaskSpec
from flora.sim.record import record_cached

VARIANTS = ("default", "position1", "position2", "view1", "object1", "object2")
TARGETS = {"process_alignment_default": 0.95, "process_alignment_ood": 0.85, "reward_rank": 0.8,
           "reward_difference": 0.6}


# --- recording (cached per bag) --------------------------------------------------------------------
# --- flows (cached per bag) ------------------------------------------------------------------------
# One cache format for every reward-quality benchmark (flora.eval.flow_cache).
_save_demo = save_demo_npz
_load_cached = load_demo_npz


def _flows(bag: Path, task: str, variant: str, seed: int, spec: TaskSpec, specs: dict, size: int,
           cache: Path) -> tuple[Demo, str]:
    """The demo of ``bag`` with the relocation method used ("default spec", "variant spec", "ground truth")."""
    from flora.flow.generator import FlowGenerator
    from flora.flow.sim_support import GroundTruthRelocator, SegmentationRenderer, reference_spec_from_sim
    from flora.sim import make_env

    cached = cache / (bag.stem + ".flow.npz")
    loaded = _load_cached(cached)  # None when missing or made by another generator version
    if loaded is not None:
        return loaded
    errors = []
    demo = None
    method = ""
    for label in ("default spec", "variant spec", "ground truth"):
        try:
            if label == "default spec":
                demo = load_demo(bag, spec, specs["default"])
            elif label == "variant spec":
                if variant == "default":
                    continue
                if variant not in specs:
                    specs[variant] = reference_spec_from_sim(task, size, seed=0, variant=variant)
                demo = load_demo(bag, spec, specs[variant])
            else:
                env = make_env(task, variant, image_size=size)
                seg = SegmentationRenderer(env)
                try:
                    env.reset(seed=seed)
                    gen = FlowGenerator(specs["default"], relocator=GroundTruthRelocator(env, seg))
                    demo = load_demo(bag, spec, generator=gen)
                finally:
                    seg.close()
                    env.close()
            method = label
            break
        except DatasetError as exc:
            errors.append(f"{label}: {exc}")
    if demo is None:
        raise DatasetError("; ".join(errors))
    cache.mkdir(parents=True, exist_ok=True)
    _save_demo(demo, method, cached)
    return demo, method


# --- scoring ---------------------------------------------------------------------------------------
def _held_potential(artifact: Any, flows: list) -> float:
    """The potential the node reports on an ended episode's final frame held on (as the horizon sums hold
    it): the episode's frames through :class:`flora.reward.EpisodePotential`, then the final one again,
    as many times as the median spans. Not the last reported value: the causal median lags a step by a
    frame, so a stage entered on the frame that ends the episode (the success) never shows in that value,
    while a held state shows it from the next frame on."""
    from flora.reward import POTENTIAL_MEDIAN_FRAMES, EpisodePotential

    node = EpisodePotential(artifact)
    value = node.start(flows[0])
    for flow in [*flows[1:], *[flows[-1]] * POTENTIAL_MEDIAN_FRAMES]:
        value = node(flow)
    return float(value.potential)


def _score(artifact: Any, demo: Demo) -> dict[str, Any]:
    from flora.reward import score_episode

    rows = score_episode(artifact, list(demo.flows), list(demo.successes))
    pot = np.array([r.potential for r in rows])
    n = len(rows)
    prog = demo.oracle_progress[:n]
    return {
        "bag": demo.name, "steps": n, "success": bool(demo.successes[:n].any()),
        "final_potential": float(pot[-1]), "max_potential": float(pot.max()),
        "held_potential": _held_potential(artifact, list(demo.flows)[:n]),
        "return": float(sum(r.reward for r in rows)), "final_progress": float(prog[-1]),
        "max_progress": float(prog.max()), "process_alignment": float(process_alignment(pot)),
        "invalid_steps": int(sum(not r.valid for r in rows)),
        "potentials": [round(float(v), 5) for v in pot], "progress": [round(float(v), 5) for v in prog],
    }


def _horizon_sums(rows: list[dict[str, Any]]) -> None:
    """Adds ``horizon_potential`` / ``horizon_progress``: sums over the set's longest episode, an episode
    that ended sooner held in its final state (the potential the node reports there, ``held_potential``;
    the progress its last)."""
    horizon = max(r["steps"] for r in rows)
    for r in rows:
        held = horizon - r["steps"]
        r["horizon_potential"] = float(np.sum(r["potentials"]) + held * r["held_potential"])
        r["horizon_progress"] = float(np.sum(r["progress"]) + held * r["progress"][-1])


def _metrics(rows: list[dict[str, Any]]) -> dict[str, Any]:
    success = [r for r in rows if r["set"] == "success"]
    flags = np.array([r["success"] for r in rows])
    out: dict[str, Any] = {
        "process_alignment": float(np.mean([r["process_alignment"] for r in success])) if success else None,
        "process_alignment_min": float(np.min([r["process_alignment"] for r in success])) if success else None,
    }
    _horizon_sums(rows)
    for name, score, ref in (("horizon", "horizon_potential", "horizon_progress"),
                             ("final", "final_potential", "final_progress"), ("max", "max_potential", "max_progress"),
                             ("return", "return", "max_progress")):
        s = np.array([r[score] for r in rows])
        out[f"reward_rank_{name}"] = float(reward_rank(s, np.array([r[ref] for r in rows])))
        out[f"reward_difference_{name}"] = (float(reward_difference(s, flags)) if 0 < flags.sum() < len(flags)
                                            else None)
    out["reward_rank"] = out["reward_rank_horizon"]
    out["reward_difference"] = out["reward_difference_horizon"]
    out["episodes"] = {k: sum(r["set"] == k for r in rows) for k in ("success", "noisy", "random")}
    out["successful_episodes"] = int(flags.sum())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", required=True)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS))
    parser.add_argument("--demos", type=int, default=5)
    parser.add_argument("--test-seed", type=int, default=100)
    parser.add_argument("--per-set", type=int, default=10)
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--labels", default="heuristic")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=LearnConfig.iterations)
    parser.add_argument("--candidates", type=int, default=LearnConfig.candidates)
    parser.add_argument("--bo-budget", type=int, default=LearnConfig.bo_budget)
    parser.add_argument("--reach-check-weight", type=float, default=LearnConfig.reach_check_weight)
    parser.add_argument("--setback-weight", type=float, default=LearnConfig.setback_weight)
    parser.add_argument("--cache", type=Path, default=Path("bench/results/reward_quality_cache"))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--relearn", action="store_true", help="learn again even if the cached artifact exists")
    args = parser.parse_args(argv)
    out = args.out or Path(f"bench/results/reward_quality_{args.task}.json")
    import torch

    torch.set_num_threads(1)
    from flora.artifact import RewardArtifact
    from flora.flow.sim_support import reference_spec_from_sim
    from flora.learning.pipeline import learn
    from flora.learning.report import write_report

    warnings.simplefilter("ignore")
    spec = TaskSpec.builtin(args.task)
    cache = args.cache / f"{args.task}_{args.image_size}"
    specs = {"default": reference_spec_from_sim(args.task, args.image_size, seed=0, variant="default")}
    envs: dict = {}
    t0 = time.perf_counter()
    result: dict[str, Any] = {"task": args.task, "image_size": args.image_size, "labels": args.labels,
                              "score": "potential vs ground-truth progress, each summed over the set's longest "
                                       "episode with ended episodes held in their last state (primary)",
                              "targets": TARGETS, "variants": {}}
    try:
        # The demonstrations: the first --demos seeds (from 0) whose bags `flora learn` can use — their
        # flow from the Flow-Generator with the task's RoI spec. A bag it would skip (relocation
        # failed: the benchmark's oracle fallback is for test episodes only) is replaced by the next
        # seed, as a person would record one more demonstration; skipped seeds are reported.
        demos, skipped = [], []
        seed = 0
        while len(demos) < args.demos and seed < 2 * args.demos + 5:
            bag = record_cached(args.task, "default", "scripted", seed, cache / "demos", args.image_size, envs)
            try:
                demo, method = _flows(bag, args.task, "default", seed, spec, specs, args.image_size, cache / "flows")
                if method != "default spec":
                    raise DatasetError(f"{bag}: relocation with the task's RoI spec failed (needed: {method})")
                demos.append(demo)
            except DatasetError as exc:
                skipped.append((bag, str(exc)))
            seed += 1
        artifact_path = cache / f"reward_{args.labels.replace('/', '_')}_seed{args.seed}.yaml"
        if artifact_path.is_file() and not args.relearn:
            artifact = RewardArtifact.load(artifact_path)
            learn_seconds = float(artifact.provenance.get("learning_seconds", float("nan")))
            label_acc = artifact.scores.get("label_accuracy")
        else:
            config = LearnConfig(labels=args.labels, seed=args.seed, iterations=args.iterations,
                                 candidates=args.candidates, bo_budget=args.bo_budget,
                                 reach_check_weight=args.reach_check_weight, setback_weight=args.setback_weight)
            t_learn = time.perf_counter()
            learned = learn([], spec, config, progress=False, log=print, demo_set=DemoSet(demos, skipped))
            learn_seconds = time.perf_counter() - t_learn
            artifact = learned.artifact
            artifact.save(artifact_path)
            write_report(artifact_path.with_suffix(".png"), artifact, spec, learned.demos, learned.labels,
                         learned.roles, learned.search)
            label_acc = learned.label_accuracy["overall"] if learned.label_accuracy else None
        print(f"learned in {learn_seconds:.0f} s: {artifact.program.description}")
        result.update(demos=[d.name for d in demos], skipped_demos=[f"{p.name}: {r}" for p, r in skipped],
                      learning_seconds=learn_seconds, label_accuracy=label_acc, program=artifact.program.source,
                      theta=dict(artifact.theta), artifact=str(artifact_path), train_val_scores=artifact.scores)
        for variant in args.variants:
            tv = time.perf_counter()
            rows: list[dict[str, Any]] = []
            methods: dict[str, int] = {}
            failures: list[str] = []
            for kind, policy in (("success", "scripted"), ("noisy", "noisy"), ("random", "random")):
                got, seed = 0, args.test_seed
                while got < args.per_set and seed < args.test_seed + 4 * args.per_set:
                    bag = record_cached(args.task, variant, policy, seed, cache / variant, args.image_size, envs)
                    seed += 1
                    try:
                        demo, method = _flows(bag, args.task, variant, seed - 1, spec, specs, args.image_size,
                                              cache / "flows")
                    except DatasetError as exc:
                        failures.append(str(exc))
                        continue
                    if kind == "success" and not demo.succeeded:
                        continue  # the test set holds successful trajectories only
                    methods[method] = methods.get(method, 0) + 1
                    rows.append({"set": kind, "seed": seed - 1, **_score(artifact, demo)})
                    got += 1
            metrics = _metrics(rows)
            metrics.update(relocation=methods, flow_failures=failures[:5], seconds=time.perf_counter() - tv,
                           trajectories=rows)
            result["variants"][variant] = metrics
            m = {k: float("nan") if v is None else v for k, v in metrics.items() if k.startswith("reward_")}
            print(f"{variant:10s} PA {metrics['process_alignment']:.3f} (min {metrics['process_alignment_min']:.2f})  "
                  f"rank {m['reward_rank']:.3f}  diff {m['reward_difference']:.3f}  | final: rank "
                  f"{m['reward_rank_final']:.3f} diff {m['reward_difference_final']:.3f}  | max: rank "
                  f"{m['reward_rank_max']:.3f} diff {m['reward_difference_max']:.3f} | return: rank "
                  f"{m['reward_rank_return']:.3f}  relocation {methods}", flush=True)
    finally:
        for env in envs.values():
            env.close()
    result["seconds"] = time.perf_counter() - t0
    write_json(out, result)
    print(f"\n{args.task}: learning {result['learning_seconds']:.0f} s, label accuracy "
          f"{result['label_accuracy'] if result['label_accuracy'] is None else round(result['label_accuracy'], 3)}")
    print(f"{'variant':10s} {'proc.align':>10s} {'rank':>7s} {'diff':>7s}   (targets: PA ≥0.95 default / ≥0.85 OOD, "
          "rank ≥0.8, diff ≥0.6)")
    for v, m in result["variants"].items():
        print(f"{v:10s} {m['process_alignment']:10.3f} {m['reward_rank']:7.3f} {m['reward_difference'] or 0:7.3f}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
