"""Offline reward learning end to end: bags → flows → labels → split → bi-level search → reward artifact.

:func:`learn` is what ``flora learn`` runs (the CLI only parses options into a :class:`LearnConfig`),
and what the benchmark calls. The artifact it returns holds the best program and θ*, the PBRS-MS
settings, the RoIs the program expects, J on train/val/D_demo and the provenance.

PBRS-MS settings chosen here (documented in the artifact itself too):

* ``φ_max = 1``: every program of the symbolic grammar, and any program using ``stage_progress``,
  yields potentials in [0, 1];
* ``K = number of subtasks``: with the staged potential (stage + within)/K, milestone k is reached
  exactly when stage k is entered, so milestones are subtask completions and PBRS-MS locks in the
  subtasks achieved (the paper's κ_k = k/K);
* bonus ``R̂_k = 0.1`` each: small beside the sparse success reward of 1 and the potential's range.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from flora.artifact import RewardArtifact, make_provenance
from flora.learning.config import LearnConfig
from flora.learning.dataset import Demo, DemoSet, load_demos, split
from flora.learning.labels import label_accuracy, make_labels
from flora.learning.proposer import Proposer
from flora.learning.search import LabelledDemo, SearchConfig, SearchResult, run_search
from flora.learning.surrogate import SurrogateScore
from flora.learning.task_spec import TaskSpec

__all__ = ["LearnConfig", "LearnResult", "learn", "make_proposer"]


@dataclass
class LearnResult:
    artifact: RewardArtifact
    demos: list[Demo]
    labels: list[np.ndarray]
    roles: list[str]
    """"train" or "val" per demo, in the order of ``demos``."""
    search: SearchResult
    label_accuracy: dict[str, float] | None
    skipped: list[tuple[Path, str]]
    seconds: float
    timings: dict[str, float]


def make_proposer(name: str, spec: TaskSpec, train: Sequence[LabelledDemo], seed: int) -> Proposer:
    """The outer-loop proposer called ``name``: ``symbolic`` here, ``llm`` from flora.learning.llm_proposer."""
    if name == "symbolic":
        from flora.learning.symbolic import SymbolicProposer

        return SymbolicProposer(spec, [d.demo for d in train], [d.labels for d in train])
    if name == "llm":
        try:
            from flora.learning import llm_proposer
        except ImportError as exc:
            raise ValueError(
                f"--proposer llm needs flora.learning.llm_proposer, which is not available ({exc})") from exc
        factory = getattr(llm_proposer, "from_env", None) or getattr(llm_proposer, "LLMProposer", None)
        if factory is None:
            raise ValueError("flora.learning.llm_proposer has neither from_env() nor LLMProposer")
        built = getattr(factory, "from_env", factory)
        try:
            return built()
        except Exception as exc:  # no endpoint configured, bad URL, ...: say so rather than crash
            raise ValueError(f"--proposer llm: cannot start the LLM proposer: {exc}") from exc
    raise ValueError(f"unknown proposer {name!r}; known: symbolic, llm")


def _scores(score: SurrogateScore) -> dict[str, float]:
    return {"J": score.total, "J_mean": score.mean, "C_stage": score.mean_stage, "C_prog": score.mean_prog,
            "C_pbrs": score.mean_pbrs, "trajectories": score.num_trajectories}


def learn(bags: Sequence[str | Path], spec: TaskSpec, config: LearnConfig | None = None, roi_spec: Any = None,
          roi_spec_path: str | None = None, progress: bool = True, log: Callable[[str], None] | None = None,
          demo_set: DemoSet | None = None) -> LearnResult:
    """Learn a reward artifact from demonstration bags (module docstring).

    Raises DatasetError (too few usable bags), LabelError (labels unavailable), SearchError (no
    candidate could be scored) or ValueError (bad options). ``demo_set`` skips reading the bags
    (the benchmark reuses flows it has already computed).
    """
    cfg = config or LearnConfig()
    say = log or (lambda _msg: None)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    if demo_set is None:
        demo_set = load_demos(bags, spec, roi_spec, min_demos=cfg.min_demos,
                              on_skip=lambda p, r: say(f"warning: skipping {p.name}: {r}"), progress=progress)
    demos = demo_set.demos
    timings["flows_s"] = time.perf_counter() - t0
    say(f"{len(demos)} demonstrations ({sum(d.length for d in demos)} frames) in {timings['flows_s']:.1f} s")
    t1 = time.perf_counter()
    labels = make_labels(cfg.labels, demos, spec, seed=cfg.seed)
    accuracy = label_accuracy(labels, demos)
    timings["labels_s"] = time.perf_counter() - t1
    if accuracy is not None:
        say(f"{cfg.labels} stage labels: {accuracy['overall']:.1%} of steps agree with the sim's true stage")
    by_name = {d.name: lab for d, lab in zip(demos, labels, strict=True)}
    train, val = split(demos, cfg.seed, cfg.train_fraction)
    train_l = [LabelledDemo(d, by_name[d.name]) for d in train]
    val_l = [LabelledDemo(d, by_name[d.name]) for d in val]
    say(f"split: {len(train)} train ({', '.join(d.name for d in train)}), {len(val)} validation "
        f"({', '.join(d.name for d in val)})")
    t2 = time.perf_counter()
    proposer = make_proposer(cfg.proposer, spec, train_l, cfg.seed)
    search_cfg = SearchConfig(iterations=cfg.iterations, candidates=cfg.candidates, top_m=cfg.top_m,
                              bo_budget=cfg.bo_budget, gamma=cfg.gamma, seed=cfg.seed,
                              reach_check_weight=cfg.reach_check_weight, reach_check_max=cfg.reach_check_max,
                              setback_weight=cfg.setback_weight)
    result = run_search(proposer, spec, train_l, val_l, search_cfg, progress=progress, log=say)
    timings["search_s"] = time.perf_counter() - t2
    best = result.best
    assert best.train is not None and best.val is not None and best.demo is not None
    names = list(demos[0].flows[0].names)
    roi_info: dict[str, Any] = {"names": names, "task": spec.task}
    if roi_spec_path:
        roi_info["spec_file"] = str(roi_spec_path)
    roi_info["flow_source"] = sorted({d.flow_source for d in demos})
    scores: dict[str, Any] = {"train": _scores(best.train), "val": _scores(best.val), "demo": _scores(best.demo),
                              "stages": dict(best.stages), "selection": best.value}
    if best.invariance is not None:
        scores["scaled_demo_J_mean"] = best.invariance
    if best.reach_gain is not None:
        scores["reach_gain_beside_target"] = best.reach_gain
    if best.setback is not None:
        scores["setback"] = best.setback
    if best.finished is not None:
        scores["demos_finished"] = best.finished
    if accuracy is not None:
        scores["label_accuracy"] = accuracy["overall"]
    seconds = time.perf_counter() - t0
    provenance = make_provenance(
        [str(b) for b in bags] or [str(d.bag) for d in demos], cfg.proposer, cfg.seed,
        task=spec.task, labels=cfg.labels,
        train=[d.name for d in train], val=[d.name for d in val],
        skipped=[{"bag": str(p), "reason": r} for p, r in demo_set.skipped],
        search={f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name not in ("proposer", "labels", "seed")},
        candidates_evaluated=len(result.history), learning_seconds=round(seconds, 1),
        settings_note="phi_max=1 (potentials in [0,1]); K = number of subtasks (milestone k = stage k entered); "
                      f"bonus {cfg.bonus} per milestone",
    )
    artifact = RewardArtifact(program=best.program, theta=best.theta, gamma=cfg.gamma,
                              num_milestones=spec.num_stages, phi_max=1.0, bonuses=cfg.bonus, roi_spec=roi_info,
                              scores=scores, provenance=provenance)
    train_names = {d.name for d in train}
    roles = ["train" if d.name in train_names else "val" for d in demos]
    return LearnResult(artifact=artifact, demos=demos, labels=labels, roles=roles, search=result,
                       label_accuracy=accuracy, skipped=demo_set.skipped, seconds=seconds, timings=timings)
