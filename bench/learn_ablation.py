"""Ablation of the reward learner on one task: the paper's Table IV variants and the neural potential.

    .venv/bin/python bench/learn_ablation.py --task box_open --out bench/results/learn_ablation.json
    .venv/bin/python bench/learn_ablation.py --quick          # bounded: smaller search, fewer fresh episodes

Data (the same for every variant and seed). ``--demos`` scripted demonstrations of ``--task`` are
recorded in the sim (``flora.sim.record.record_episodes``, seeds 0..), the RoI spec is made from the
sim's reference frame, the Flow-Generator turns the camera topics into motion flows
(``flora.learning.dataset.load_demos``), stage labels come from ``--labels`` (the no-model
``heuristic`` by default; ``oracle`` is the sim's truth) and the demos are split 60/40
(``--split-seed``). Fresh trajectories for the reward-quality columns are recorded the same way
from seeds the demos never used: ``--fresh-scripted`` successful ones, ``--fresh-partial`` partial
successes (D_PS) and ``--fresh-random`` random ones (10 each by default, as ``bench/reward_quality.py``).

Variants (Table IV; every one uses the same proposer, ``--proposer``, and the same search code,
``flora.learning.search.run_search``, only its budget knobs differ):

=================  ======================================================================================
hybrid             the full method: N rounds of K proposals with reflection, each tuned by BO (B evals)
reflection only    the same N×K outer loop with reflection, θ fixed at the proposer's initial values
                   (each parameter pinned at its default, so the inner loop evaluates only the warm start)
BO only            one proposed structure (the first proposal: ``iterations = 1, candidates = 1``), tuned
                   by BO — no reflection, no iteration
direct             one proposed structure at its initial θ: no BO, no reflection
neural             "− Symbolic Function": a small causal transformer on the same flows and labels,
                   trained to a differentiable relaxation of J (``flora.learning.neural_potential``)
=================  ======================================================================================

Columns, each the mean ± standard deviation over ``--seeds`` (the seed drives the proposer's
random choices, BO and the network's initialisation; data and split stay fixed):

* ``J train`` / ``J val``: the exact surrogate J (mean per demonstration; with λ = 1 its maximum is
  3) of the selected program at θ* on D_train and D_val;
* ``C_stage`` / ``C_prog`` / ``C_pbrs``: J's terms on all demonstrations (the set the outer loop
  selects on);
* ``ProcAlign``: mean process alignment ρ(φ_t, t) on the fresh *successful* trajectories;
* ``RewRank``: Spearman ρ, over all fresh trajectories, between a trajectory's score — its **final
  potential** — and its reference, the sim's **final true task progress** (Meta-World's dense return
  plays this role in the paper). The same primary choice as ``bench/reward_quality.py``, so the
  numbers compare;
* ``RewDiff``: the reward difference (normalised score of successful minus failed trajectories,
  success = the sim's success flag at any step) of the same scores;
* ``evals`` / ``s``: candidates scored and wall time per run.

Runtime on these 2 shared cores: ``--quick`` about 2–4 minutes, the default about 5–10.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from flora.eval.results import write_json

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering for the recorder

VARIANTS = ("hybrid", "reflection only", "BO only", "direct", "neural")


@dataclass(frozen=True)
class Budget:
    """Search budget of the full method; the reduced variants are derived from it (module docstring)."""

    iterations: int = 4
    candidates: int = 6
    top_m: int = 3
    bo_budget: int = 16
    neural_steps: int = 300


def variant_budget(name: str, budget: Budget) -> tuple[dict[str, int], bool]:
    """The SearchConfig knobs of one Table IV variant, and whether θ stays at the proposer's values."""
    full = {"iterations": budget.iterations, "candidates": budget.candidates, "top_m": budget.top_m,
            "bo_budget": budget.bo_budget}
    if name == "hybrid":
        return full, False
    if name == "reflection only":
        return {**full, **_NO_BO}, True
    if name == "BO only":
        return {**full, "iterations": 1, "candidates": 1}, False
    if name == "direct":
        return {**full, "iterations": 1, "candidates": 1, **_NO_BO}, True
    raise ValueError(f"not a search variant: {name!r}")


# "No BO" is run as BO over pinned parameters (low = high = the proposer's default), so the inner loop
# can only evaluate the warm start; two evaluations (both of it) because bo.maximize_ucb cannot run
# with budget 1 or initial_points 1 (torch's SobolEngine.draw(0) raises; reported upstream).
_NO_BO = {"bo_budget": 2, "bo_initial_points": 2}


class PinnedProposer:
    """Wraps a proposer so that every parameter it declares is pinned at its default (θ fixed, no BO)."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.name = f"{getattr(inner, 'name', 'proposer')}+pinned"

    def propose(self, context: object, k: int, rng: np.random.Generator) -> tuple[list, object]:
        from flora.potential import ParameterSpec, PotentialProgram

        programs, stats = self.inner.propose(context, k, rng)
        pinned = [PotentialProgram(p.name, p.source, tuple(ParameterSpec(q.name, q.default, q.default, q.default,
                                                                         q.description) for q in p.parameters),
                                   p.description) for p in programs]
        return pinned, stats


@dataclass
class Data:
    spec: object
    train: list  # LabelledDemo
    val: list
    fresh: list  # Demo
    label_accuracy: float | None
    seconds: float


def prepare_data(args: argparse.Namespace, workdir: Path, say: Callable[[str], None]) -> Data:
    from flora.flow.sim_support import reference_spec_from_sim
    from flora.learning.dataset import load_demos, split
    from flora.learning.labels import label_accuracy, make_labels
    from flora.learning.search import LabelledDemo
    from flora.learning.task_spec import TaskSpec
    from flora.sim.record import record_episodes

    t0 = time.perf_counter()
    spec = TaskSpec.builtin(args.task)
    roi_spec = reference_spec_from_sim(args.task, args.image_size, seed=0)
    rec = record_episodes(args.task, "default", args.demos, 0, workdir / "demos", policy="scripted",
                          image_size=args.image_size, progress=False)
    demos = load_demos(rec.bags, spec, roi_spec, on_skip=lambda p, r: say(f"skipping demo {p.name}: {r}")).demos
    labels = make_labels(args.labels, demos, spec, seed=0)
    accuracy = label_accuracy(labels, demos)
    labelled = [LabelledDemo(d, lab) for d, lab in zip(demos, labels, strict=True)]
    train, val = split(labelled, seed=args.split_seed)
    fresh = []
    for policy, count, seed in (("scripted", args.fresh_scripted, 1000), ("partial", args.fresh_partial, 2000),
                                ("random", args.fresh_random, 3000)):
        if count:
            bags = record_episodes(args.task, "default", count, seed, workdir / f"fresh_{policy}", policy=policy,
                                   image_size=args.image_size, progress=False).bags
            fresh += load_demos(bags, spec, roi_spec, min_demos=1,
                                on_skip=lambda p, r: say(f"skipping fresh {p.name}: {r}")).demos
    seconds = time.perf_counter() - t0
    say(f"data: {len(demos)} demos ({len(train)} train / {len(val)} val, {sum(d.length for d in demos)} frames), "
        f"{len(fresh)} fresh trajectories ({sum(d.succeeded for d in fresh)} successful), labels {args.labels}"
        + (f" ({accuracy['overall']:.1%} agree with the sim)" if accuracy else "") + f", {seconds:.0f} s")
    return Data(spec, train, val, fresh, accuracy["overall"] if accuracy else None, seconds)


def fresh_metrics(potentials: Callable[[Sequence], np.ndarray], fresh: Sequence) -> dict[str, float]:
    """ProcAlign, RewRank, RewDiff on the fresh trajectories (module docstring); NaN where undefined."""
    from flora.eval.metrics import process_alignment, reward_difference, reward_rank
    from flora.potential import ProgramError

    aligns, scores, refs, success = [], [], [], []
    failures = 0
    for demo in fresh:
        try:
            p = np.asarray(potentials(demo.flows), dtype=np.float64)
        except (ProgramError, ValueError):
            failures += 1  # a program that fails on an unseen trajectory is a finding, not a crash
            continue
        if demo.succeeded:
            aligns.append(process_alignment(p))
        scores.append(float(p[-1]))
        refs.append(float(demo.oracle_progress[-1]) if demo.oracle_progress is not None else math.nan)
        success.append(demo.succeeded)
    out = {"proc_align": float(np.mean(aligns)) if aligns else math.nan, "fresh_failures": failures}
    ok = np.isfinite(refs)
    out["reward_rank"] = reward_rank(np.array(scores)[ok], np.array(refs)[ok]) if ok.sum() >= 2 else math.nan
    both = 0 < sum(success) < len(success)
    out["reward_diff"] = reward_difference(scores, np.array(success, dtype=bool)) if both else math.nan
    return out


def run_search_variant(name: str, seed: int, data: Data, args: argparse.Namespace, budget: Budget) -> dict:
    from flora.learning.pipeline import make_proposer
    from flora.learning.search import SearchConfig, run_search
    from flora.potential import compile_program

    knobs, pinned = variant_budget(name, budget)
    t0 = time.perf_counter()
    proposer = make_proposer(args.proposer, data.spec, data.train, seed)
    if pinned:
        proposer = PinnedProposer(proposer)
    result = run_search(proposer, data.spec, data.train, data.val,
                        SearchConfig(**knobs, gamma=args.gamma, seed=seed), progress=False)
    seconds = time.perf_counter() - t0
    best = result.best
    compiled = compile_program(best.program)
    row = {
        "variant": name, "seed": seed, **knobs, "theta_fixed": pinned,
        "J_train": best.train.mean, "J_val": best.val.mean, "J_demo": best.demo.mean,
        "C_stage": best.demo.mean_stage, "C_prog": best.demo.mean_prog, "C_pbrs": best.demo.mean_pbrs,
        "evaluated": len(result.history), "seconds": seconds,
        "invalid_proposals": sum(s.invalid for s in result.proposal_stats),
        "program": best.program.name, "theta": best.theta, "source": best.program.source,
    }
    row.update(fresh_metrics(lambda flows: compiled.evaluate_trajectory(flows, best.theta)[0], data.fresh))
    return row


def run_neural(seed: int, data: Data, args: argparse.Namespace, budget: Budget) -> dict:
    from flora.learning.neural_potential import NeuralPotential, NeuralPotentialConfig

    t0 = time.perf_counter()
    config = NeuralPotentialConfig(steps=budget.neural_steps, gamma=args.gamma, seed=seed, threads=args.threads)
    model = NeuralPotential(data.spec.rois, data.spec.num_stages, config)
    model.fit([d.demo.flows for d in data.train], [d.labels for d in data.train])
    everything = [*data.train, *data.val]
    scores = {part: model.score([d.demo.flows for d in demos], [d.labels for d in demos])
              for part, demos in (("train", data.train), ("val", data.val), ("demo", everything))}
    row = {
        "variant": "neural", "seed": seed, "steps": budget.neural_steps,
        "J_train": scores["train"].mean, "J_val": scores["val"].mean, "J_demo": scores["demo"].mean,
        "C_stage": scores["demo"].mean_stage, "C_prog": scores["demo"].mean_prog, "C_pbrs": scores["demo"].mean_pbrs,
        "evaluated": 1, "seconds": time.perf_counter() - t0,
        "loss_first": model.history[0]["loss"] if model.history else math.nan,
        "loss_last": model.history[-1]["loss"] if model.history else math.nan,
    }
    row.update(fresh_metrics(lambda flows: model.predict(flows)[0], data.fresh))
    return row


COLUMNS = (("J train", "J_train"), ("J val", "J_val"), ("C_stage", "C_stage"), ("C_prog", "C_prog"),
           ("C_pbrs", "C_pbrs"), ("ProcAlign", "proc_align"), ("RewRank", "reward_rank"),
           ("RewDiff", "reward_diff"), ("evals", "evaluated"), ("s", "seconds"))


def summarise(rows: Sequence[dict]) -> dict[str, dict[str, tuple[float, float]]]:
    """variant → column → (mean, std over seeds), NaN-aware."""
    out: dict[str, dict[str, tuple[float, float]]] = {}
    for variant in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == variant]
        out[variant] = {}
        for _, key in COLUMNS:
            values = [float(r[key]) for r in mine if key in r and math.isfinite(float(r[key]))]
            mean = statistics.fmean(values) if values else math.nan
            std = statistics.pstdev(values) if len(values) > 1 else 0.0 if values else math.nan
            out[variant][key] = (mean, std)
    return out


def table(summary: dict[str, dict[str, tuple[float, float]]], seeds: int) -> str:
    def cell(key: str, mean: float, std: float) -> str:
        if not math.isfinite(mean):
            return "n/a"
        if key in ("evaluated", "seconds"):
            return f"{mean:.0f}"
        return f"{mean:.2f}±{std:.2f}"

    header = ["variant"] + [name for name, _ in COLUMNS]
    lines = [[v] + [cell(k, *summary[v][k]) for _, k in COLUMNS] for v in summary]
    widths = [max(len(r[i]) for r in [header, *lines]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    out = [fmt.format(*header), fmt.format(*["-" * w for w in widths])]
    out += [fmt.format(*r) for r in lines]
    out.append(f"(mean ± std over {seeds} seed{'s' if seeds != 1 else ''}; J per demo, max 3)")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="box_open", help="sim task (default box_open)")
    parser.add_argument("--demos", type=int, default=5, help="scripted demonstrations (default 5)")
    parser.add_argument("--image-size", type=int, default=128, help="camera image size in pixels (default 128)")
    parser.add_argument("--labels", default="heuristic", help="stage labels: heuristic (default), oracle, a file")
    parser.add_argument("--proposer", default="symbolic", choices=("symbolic", "llm"),
                        help="outer-loop proposer (llm reads FLORA_LLM_BASE_URL / FLORA_LLM_MODEL)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="search seeds (default 0 1 2)")
    parser.add_argument("--split-seed", type=int, default=0, help="seed of the 60/40 train/val split")
    parser.add_argument("--iterations", type=int, default=None, help="N of the full method (default 4, quick 2)")
    parser.add_argument("--candidates", type=int, default=None, help="K per round (default 6, quick 4)")
    parser.add_argument("--bo-budget", type=int, default=None, help="BO evaluations per candidate (16, quick 8)")
    parser.add_argument("--neural-steps", type=int, default=None, help="training steps of the network (300, quick 150)")
    parser.add_argument("--fresh-scripted", type=int, default=None, help="fresh successful episodes (10, quick 4)")
    parser.add_argument("--fresh-partial", type=int, default=None, help="fresh partial successes (10, quick 3)")
    parser.add_argument("--fresh-random", type=int, default=None, help="fresh random episodes (10, quick 2)")
    parser.add_argument("--gamma", type=float, default=0.99, help="γ of C_pbrs (default 0.99)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS, metavar="VARIANT",
                        help=f"which rows to run (default all: {', '.join(VARIANTS)})")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: shared machine)")
    parser.add_argument("--quick", action="store_true", help="bounded run: smaller budgets (see the defaults)")
    parser.add_argument("--workdir", type=Path, default=None, help="where bags go (default a temporary directory)")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)

    quick = args.quick
    for name, full, small in (("fresh_scripted", 10, 4), ("fresh_partial", 10, 3), ("fresh_random", 10, 2)):
        if getattr(args, name) is None:
            setattr(args, name, small if quick else full)
    defaults = Budget(iterations=2, candidates=4, bo_budget=8, neural_steps=150) if quick else Budget()
    budget = Budget(iterations=args.iterations or defaults.iterations,
                    candidates=args.candidates or defaults.candidates, top_m=defaults.top_m,
                    bo_budget=args.bo_budget or defaults.bo_budget,
                    neural_steps=args.neural_steps or defaults.neural_steps)

    import torch

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)

    def say(message: str) -> None:
        print(message, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="learn_ablation_") as tmp:
        workdir = args.workdir or Path(tmp)
        data = prepare_data(args, workdir, say)
        rows = []
        for seed in args.seeds:
            for variant in args.variants:
                row = (run_neural(seed, data, args, budget) if variant == "neural"
                       else run_search_variant(variant, seed, data, args, budget))
                rows.append(row)
                say(f"seed {seed} {variant:<16} J train {row['J_train']:.3f} val {row['J_val']:.3f} "
                    f"ProcAlign {row['proc_align']:.2f} RewRank {row['reward_rank']:.2f} "
                    f"({row['evaluated']} evaluated, {row['seconds']:.1f} s)")
    summary = summarise(rows)
    print(f"Learning ablation on {args.task} ({args.demos} demos, labels {args.labels}, proposer {args.proposer}; "
          f"full method N={budget.iterations} K={budget.candidates} BO={budget.bo_budget})")
    print(table(summary, len(args.seeds)))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        record = {
            "benchmark": "learn_ablation", "task": args.task, "demos": args.demos, "labels": args.labels,
            "label_accuracy": data.label_accuracy, "proposer": args.proposer, "seeds": args.seeds,
            "quick": quick, "budget": asdict(budget), "gamma": args.gamma, "image_size": args.image_size,
            "split": {"train": [d.demo.name for d in data.train], "val": [d.demo.name for d in data.val]},
            "fresh": {"trajectories": len(data.fresh), "successful": int(sum(d.succeeded for d in data.fresh))},
            "summary": {v: {k: {"mean": m, "std": s} for k, (m, s) in cols.items()} for v, cols in summary.items()},
            "runs": rows, "data_seconds": data.seconds, "total_seconds": time.perf_counter() - t0,
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "torch_threads": args.threads, "cpus": os.cpu_count()},
        }
        write_json(args.out, record, indent=2)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
