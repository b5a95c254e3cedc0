"""The bi-level search (paper V-D, Algorithm 1): proposer outer loop, BO inner loop, J on the splits.

For ``iterations`` rounds the proposer returns ``candidates`` programs φ_k (each with an initial
θ_k, its parameters' defaults). For each, the inner loop finds ``θ*_k = argmax_θ J(θ; φ_k, D_train)``
by GP-UCB (:func:`flora.learning.bo.maximize_ucb`, warm-started at θ_k; J is the paper's *sum* over
the training trajectories), then the candidate is scored on the whole demonstration set,
``v_k = J(φ_k, θ*_k; D_demo)`` (reported as a mean per trajectory so sets of different sizes
compare), and on the validation split alone. The top-m candidates so far, in the selection's
order (reach gate first, then v_k; below), form the reflection set handed to the proposer next
round (best first, with per-term and per-stage scores and a short description of their potential
curves); the best candidate ever seen is kept (Algorithm 1's ``v_best``) and returned.

Selection value (a deviation from the paper, on by default): v_k is averaged with J on altered
copies of D_demo — *scaled* by 0.85 and 1.15 about the canonical frame's origin
(``invariance_scales``), and *started late*, 30 % into the first stage (``invariance_late_start``).
Five demonstrations of one setup cannot tell a program that measures "the handle rose 8 cm" or
"the gripper came down from where the demos started" from one that measures "the handle rose
60 % of its way" or "the gripper covered its distance to the handle"; on a bigger object or from
another start only the second kind still works. The altered copies (what another object size and
another start configuration do to what a program measures) let the outer loop prefer the
invariant structure; θ is still tuned on D_train alone.

Reach check (measured always; in the selection with ``reach_check_weight`` > 0, the default): a first
stage that a gripper completes by moving *beside* its target is gameable — an RL policy finds that
motion (measured: a reach stage scored on the gripper's height alone trained RLPD to descend
anywhere, 0/20 successes at 12k steps in ``bench/rl_sim.py``). Each demo's first-stage frames are
replayed with the gripper RoI's points pushed sideways, gradually, until they end
``reach_check_offset`` metres to the side (along the canonical x and y axes); ``reach_gain`` is the
share of the real reach's potential gain that this fake reach still earns (worst axis, mean over
demos, in [0, 1]; reported in the artifact's scores), and ``reach_check_weight × reach_gain`` is
subtracted from the selection value (and, scaled to the training split, from the inner loop's
objective, so BO does not loosen a goal until any approach completes the reach). Needs the
gripper's RoI (``reach_check_roi``; off otherwise). The selection also gates on it: a candidate whose
gain exceeds ``reach_check_max`` (0.5) is chosen only when no candidate stays within it.

Setback check (measured always; in the selection and the inner loop with ``setback_weight`` > 0): on a
demonstration the potential should not fall and stay fallen. ``setback`` is a demo's largest drop of
its potential (smoothed by a running median over ``setback_window`` frames, so a one-frame tracking
glitch does not count) below the best it reached before; the mean over the demos is reported in the
artifact's scores and ``setback_weight × setback`` is subtracted from the selection value (scaled to
the training split, from the inner loop's objective). Why, measured (``bench/rl_sim.py``, box_open): a
reach stage scored on ``min_distance(gripper, handle)`` with its goal at 3.5 cm fell from 1/3 to 0.25
when the closing fingers hid the handle's nearest points (their re-seeded replacements lie farther)
and stayed there until the lid rose — RLPD learned to hover at the handle, 0/20 at 4k env steps; the
same program with the goal at 6.5 cm (no setback) gave 17/20 at 4k. J alone prefers the tighter goal: its
C_pbrs and C_prog count a finished stage's plateau against it, and the fall costs them one frame.

Finish rule: every demonstration succeeds on its last frame, so that frame must be in the stage it is
labelled (the last), where the potential is at its top. J counts it as one frame of a demo's stage
alignment, and a last stage that the labels give a frame or two is nearly free to lose: measured on
Meta-World lever-pull (session 26), BO tuned the last stage's goal so far the other way that its gate,
``progress > 0.95 and Δvertical_offset(gripper, target) > 6.6 cm``, could never hold; no demo entered
it, and a failed attempt that got as far scored as high as a success. So θ* is the best of the θ the
inner loop evaluated among those with which the most training demos end in their labelled stage
(BO's own best when it finishes them all); ``demos_finished`` (over D_demo) is reported.

Per-stage scores given to the proposer (over D_demo):

* ``stage_acc/k`` — fraction of frames labelled k whose predicted stage is k;
* ``within_prog/k`` — mean Spearman ρ of p_t against time inside the segments labelled k
  (segments of 3+ frames; 1.0 where none), i.e. is the potential monotone within that stage.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from flora.eval.metrics import spearman
from flora.flow.motion_flow import MotionFlow
from flora.learning.bo import BOConfig, maximize_ucb
from flora.learning.dataset import Demo
from flora.learning.proposer import ProposalContext, ProposalStats, Proposer, ScoredCandidate
from flora.learning.surrogate import SurrogateScore, SurrogateWeights, surrogate_objective
from flora.learning.task_spec import TaskSpec
from flora.potential import (
    CompiledPotential,
    PotentialProgram,
    ProgramError,
    compile_program,
    describe_language,
    describe_primitives,
)

__all__ = [
    "CandidateRecord",
    "LabelledDemo",
    "SearchConfig",
    "SearchError",
    "SearchResult",
    "evaluate",
    "late_start_demos",
    "run_search",
    "scaled_demos",
    "stage_diagnostics",
]


class SearchError(RuntimeError):
    """The search produced no usable candidate (every program failed); the message says why."""


@dataclass(frozen=True)
class LabelledDemo:
    """A demo and its per-step stage labels μ_t."""

    demo: Demo
    labels: np.ndarray


@dataclass(frozen=True)
class SearchConfig:
    """Budget and objective of the bi-level search."""

    iterations: int = 4
    """N: outer-loop rounds."""
    candidates: int = 6
    """K: programs proposed per round."""
    top_m: int = 3
    """m: size of the reflection set."""
    bo_budget: int = 16
    """Objective evaluations of the inner loop per candidate (warm start and initial design included)."""
    bo_initial_points: int = 4
    """Warm start plus Sobol points before the first GP fit."""
    bo_beta: float = 2.0
    """UCB exploration weight β."""
    gamma: float = 0.99
    """Discount in C_pbrs (and the artifact's γ): must equal the learner's discount."""
    weights: SurrogateWeights = field(default_factory=SurrogateWeights)
    """λ1..λ3 of J."""
    seed: int = 0
    time_limit_s: float = 0.05
    """Sandbox time bound per frame for candidate programs."""
    invariance_scales: tuple[float, ...] = (0.85, 1.15)
    """Scene scales of the invariance check in the selection value."""
    invariance_late_start: float = 0.3
    """Fraction of the first stage's frames cut from the start of each demo for the invariance check
    (0: no such check). With no scales and no late start the selection value is the paper's v_k."""
    reach_check_offset: float = 0.20
    """Metres the gripper ends beside its first-stage target in the reach check (module docstring)."""
    reach_check_roi: str = "gripper"
    """The RoI the reach check pushes sideways: the robot's gripper (the check is off when no RoI has this name)."""
    reach_check_weight: float = 0.5
    """Weight of the reach check's gain in the selection value and the inner loop (0: measured and reported only).
    Measured on box_open (bench/rl_sim.py, 12k env steps): without it the search chose a reach scored on the
    gripper's height alone (gain 1.0) and RLPD learned to descend anywhere (0/20); with 0.5 (and the setback
    check) it chose min distance gripper–handle (gain 0.03) and RLPD reached 20/20 at 12k env steps. Costs
    process alignment on some variants (bench/reward_quality.py); the Meta-World figures were measured without it."""
    reach_check_max: float = 0.5
    """The selection's gate: a candidate whose reach gain exceeds this is chosen only when no candidate stays
    within it (1: no gate). The weight alone is a trade against J, and J can pay for a gameable reach:
    measured on box_open seeds 0-4 (bench/rl_sim.py's cache), the weight alone let the search choose a reach
    scored on the gripper's height (gain 1.0) over every distance-scored reach."""
    setback_weight: float = 2.0
    """Weight of the setback check (module docstring) in the selection value and the inner loop (0: reported only)."""
    setback_window: int = 3
    """Frames of the running median the setback check smooths each demo's potential with (odd, >= 1)."""

    def __post_init__(self) -> None:
        if self.setback_window < 1 or self.setback_window % 2 == 0:
            raise ValueError(f"setback_window must be an odd number >= 1, got {self.setback_window}")
        for name in ("iterations", "candidates", "top_m", "bo_budget", "bo_initial_points"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")


@dataclass
class CandidateRecord:
    """One candidate after its inner loop."""

    program: PotentialProgram
    theta: dict[str, float]
    iteration: int
    train: SurrogateScore | None = None
    val: SurrogateScore | None = None
    demo: SurrogateScore | None = None
    value: float = -math.inf
    """The selection value: J per trajectory on D_demo (the paper's v_k), averaged with the invariance
    check when one is configured; −inf when the program failed."""
    stages: dict[str, float] = field(default_factory=dict)
    bo_evaluations: int = 0
    bo_failures: int = 0
    seconds: float = 0.0
    error: str = ""
    invariance: float | None = None
    """J per trajectory on D_demo with the scene scaled (``SearchConfig.invariance_scales``), mean."""
    reach_gain: float | None = None
    """Share of the first stage's potential gain a gripper reaching beside the target still earns (reach check)."""
    setback: float | None = None
    """Mean over D_demo of each demo's largest sustained fall of the potential below its best so far."""
    finished: float | None = None
    """Share of D_demo whose last frame is in the stage it is labelled (the finish rule, module docstring)."""
    curves: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    """(potentials, stages) per demo of D_demo (train first, then val) at θ*."""

    def scored(self) -> ScoredCandidate:
        """The candidate as the reflection set holds it."""
        assert self.train is not None and self.val is not None and self.demo is not None
        terms = {"c_stage": self.demo.mean_stage, "c_prog": self.demo.mean_prog, "c_pbrs": self.demo.mean_pbrs,
                 "J_demo": self.demo.mean, "selection": self.value, **self.stages}
        if self.invariance is not None:
            terms["J_scaled"] = self.invariance
        if self.reach_gain is not None:
            terms["reach_gain_beside_target"] = self.reach_gain
        if self.setback is not None:
            terms["setback"] = self.setback
        if self.finished is not None:
            terms["demos_finished"] = self.finished
        return ScoredCandidate(program=self.program, theta=dict(self.theta), train_score=self.train.mean,
                               val_score=self.val.mean, terms=terms, curve_summary=self.curve_summary(),
                               iteration=self.iteration)

    def curve_summary(self, points: int = 5) -> str:
        lines = []
        for i, (p, s) in enumerate(self.curves):
            at = np.linspace(0, len(p) - 1, points).round().astype(int)
            runs = _runs(s)
            lines.append(f"demo {i}: p at {', '.join(f'{q:.0%}' for q in np.linspace(0, 1, points))} of time = "
                         f"{', '.join(f'{p[j]:.2f}' for j in at)}; predicted stages {runs}")
        return "\n".join(lines)


def _runs(stages: np.ndarray) -> str:
    out, start = [], 0
    for t in range(1, len(stages) + 1):
        if t == len(stages) or stages[t] != stages[start]:
            out.append(f"{int(stages[start])}×{t - start}")
            start = t
    return " ".join(out)


@dataclass
class SearchResult:
    best: CandidateRecord
    history: list[CandidateRecord]
    best_per_iteration: list[float]
    proposal_stats: list[ProposalStats]
    seconds: float


def stage_diagnostics(curves: Sequence[tuple[np.ndarray, np.ndarray]], labels: Sequence[np.ndarray],
                      num_stages: int) -> dict[str, float]:
    """``stage_acc/k`` and ``within_prog/k`` over trajectories (module docstring)."""
    out: dict[str, float] = {}
    for k in range(num_stages):
        hits = total = 0
        rhos = []
        for (p, s), lab in zip(curves, labels, strict=True):
            mask = lab == k
            hits += int(np.count_nonzero(s[mask] == k))
            total += int(mask.sum())
            idx = np.flatnonzero(mask)
            if len(idx) >= 3:
                seg = p[idx[0]: idx[-1] + 1]
                rhos.append(spearman(seg, np.arange(len(seg), dtype=np.float64)) if np.ptp(seg) > 0 else 0.0)
        out[f"stage_acc/{k}"] = hits / total if total else 1.0
        out[f"within_prog/{k}"] = float(np.mean(rhos)) if rhos else 1.0
    return out


def scaled_demos(demos: Sequence[LabelledDemo], factor: float) -> list[LabelledDemo]:
    """The demos with every point scaled by ``factor`` about the canonical frame's origin (same labels).

    A scene ``factor`` times as large, seen in the same object-centric frame: what an object of
    another size (the Object-OOD shift) does to the quantities a program measures in metres.
    Rotations and normalised progress are unchanged by it; absolute thresholds are not.
    """
    out = []
    for d in demos:
        flows = tuple(MotionFlow(f.names, f.counts, f.points * factor, f.visible, f.canonical_frame_id,
                                 None if f.centres is None else f.centres * factor) for f in d.demo.flows)
        out.append(LabelledDemo(replace(d.demo, flows=flows), d.labels))
    return out


def _first_stage_frames(d: LabelledDemo) -> int:
    """Frames of the demo's first run of labels (its first stage)."""
    return int(np.count_nonzero(np.cumsum(d.labels != d.labels[0]) == 0))


def late_start_demos(demos: Sequence[LabelledDemo], fraction: float) -> list[LabelledDemo]:
    """The demos starting ``fraction`` of the way into their first labelled stage (same labels after).

    As if the episode had begun with the gripper part of the way to the object — what a different
    start configuration (the Position-OOD shift) does: o_0 is another state, so a program must
    measure progress from where the episode began, not from where the demos happened to begin.
    """
    out = []
    for d in demos:
        cut = min(int(fraction * _first_stage_frames(d)), d.demo.length - 2)
        if cut <= 0:
            out.append(d)
            continue
        demo = d.demo
        out.append(LabelledDemo(replace(
            demo, flows=demo.flows[cut:], successes=demo.successes[cut:], stamps_ns=demo.stamps_ns[cut:],
            oracle_stages=None if demo.oracle_stages is None else demo.oracle_stages[cut:],
            oracle_progress=None if demo.oracle_progress is None else demo.oracle_progress[cut:]), d.labels[cut:]))
    return out


def sideways_reach_flows(d: LabelledDemo, gripper: str, offset: np.ndarray) -> list[MotionFlow] | None:
    """The demo's first-stage flows with the gripper's points pushed sideways, linearly, to ``offset`` at its end.

    None when the first stage is shorter than 2 frames or the demo has no such RoI.
    """
    first = min(_first_stage_frames(d), d.demo.length)
    if first < 2 or gripper not in d.demo.flows[0].names:
        return None
    out = []
    for t, f in enumerate(d.demo.flows[:first]):
        points = np.array(f.points, dtype=float, copy=True)
        i = f.names.index(gripper)
        start = int(np.sum(f.counts[:i]))
        points[start:start + int(f.counts[i])] += offset * (t / (first - 1))
        centres = None if f.centres is None else np.array(f.centres, dtype=float, copy=True)
        if centres is not None:
            centres[i] += offset * (t / (first - 1))
        out.append(MotionFlow(f.names, f.counts, points, f.visible, f.canonical_frame_id, centres))
    return out


def setback(potentials: np.ndarray, window: int = 3) -> float:
    """Largest fall of ``potentials`` below their best so far, after a running median over ``window`` frames.

    The median (edges padded with the end values) removes falls shorter than ``window // 2 + 1`` frames: a
    tracking glitch of one frame is not a setback, a potential that drops and stays down is.
    """
    p = np.asarray(potentials, dtype=float).reshape(-1)
    if p.size == 0:
        return 0.0
    half = window // 2
    padded = np.pad(p, (half, half), mode="edge")
    smooth = np.median(np.lib.stride_tricks.sliding_window_view(padded, window), axis=1)
    return float(np.max(np.maximum.accumulate(smooth) - smooth))


def finished_share(curves: Sequence[tuple[np.ndarray, np.ndarray]], demos: Sequence[LabelledDemo]) -> float:
    """Share of ``demos`` whose last frame's predicted stage is the stage it is labelled (1 with no demos)."""
    if not demos:
        return 1.0
    return float(np.mean([int(s[-1]) == int(d.labels[-1]) for (_, s), d in zip(curves, demos, strict=True)]))


def mean_setback(curves: Sequence[tuple[np.ndarray, np.ndarray]], window: int) -> float:
    """:func:`setback` averaged over the demos' (potentials, stages) curves."""
    return float(np.mean([setback(p, window) for p, _ in curves])) if curves else 0.0


def reach_gain(compiled: CompiledPotential, theta: dict[str, float], demos: Sequence[LabelledDemo],
               offset: float, gripper: str = "gripper") -> float | None:
    """Share of each demo's first-stage potential gain that a gripper ending ``offset`` m beside it keeps.

    Per demo: (φ_fake(end) − φ(0)) / (φ(end) − φ(0)) over the first stage's frames, clipped to [0, 1],
    the worse of the canonical x and y directions (1 when the real reach gains nothing: such a stage
    cannot tell reaching apart either); mean over demos. None when no demo has a first stage of 2+
    frames or none has the gripper's RoI.
    """
    gains = []
    for d in demos:
        first = min(_first_stage_frames(d), d.demo.length)
        if first < 2 or gripper not in d.demo.flows[0].names:
            continue
        real, _ = compiled.evaluate_trajectory(d.demo.flows[:first], theta)
        if real[-1] - real[0] <= 1e-6:
            gains.append(1.0)  # a first stage that earns nothing on the real reach does not tell reaching apart
            continue
        worst = 0.0
        for axis in range(2):
            flows = sideways_reach_flows(d, gripper, offset * np.eye(3)[axis])
            if flows is None:
                break
            try:
                fake, _ = compiled.evaluate_trajectory(flows, theta)
            except ProgramError:  # a program that fails off the demos' path is judged on the demos alone
                break
            worst = max(worst, float(np.clip((fake[-1] - fake[0]) / (real[-1] - real[0]), 0.0, 1.0)))
        else:
            gains.append(worst)
    return float(np.mean(gains)) if gains else None


def evaluate(compiled: CompiledPotential, theta: dict[str, float], demos: Sequence[LabelledDemo], gamma: float,
             weights: SurrogateWeights) -> tuple[SurrogateScore, list[tuple[np.ndarray, np.ndarray]]]:
    """J of a compiled program at θ over ``demos``, with each demo's (potentials, stages)."""
    curves = [compiled.evaluate_trajectory(d.demo.flows, theta) for d in demos]
    score = surrogate_objective([(p, s, d.labels) for (p, s), d in zip(curves, demos, strict=True)], gamma, weights)
    return score, curves


def _inner_loop(program: PotentialProgram, iteration: int, train: Sequence[LabelledDemo],
                val: Sequence[LabelledDemo], config: SearchConfig, num_stages: int, seed: int) -> CandidateRecord:
    record = CandidateRecord(program=program, theta=program.defaults(), iteration=iteration)
    t0 = time.perf_counter()
    try:
        compiled = compile_program(program, config.time_limit_s)
    except ProgramError as exc:
        record.error = f"does not compile: {exc}"
        record.seconds = time.perf_counter() - t0
        return record
    names = list(program.parameter_names)
    low = np.array([program.parameter(n).low for n in names])
    high = np.array([program.parameter(n).high for n in names])
    x0 = np.array([program.parameter(n).default for n in names])

    finished_at: dict[bytes, float] = {}  # share of the training demos finished, per evaluated θ (bo.xs)

    def objective(x: np.ndarray) -> float:
        theta = dict(zip(names, (float(v) for v in x), strict=True))
        score, curves = evaluate(compiled, theta, train, config.gamma, config.weights)
        total = score.total
        finished_at[np.asarray(x, dtype=float).tobytes()] = finished_share(curves, train)
        if config.setback_weight > 0:  # θ decides it: a goal the stage cannot hold through the next one
            total -= config.setback_weight * len(train) * mean_setback(curves, config.setback_window)
        if config.reach_check_weight > 0:  # θ too: a goal so loose that any approach completes the reach
            gain = reach_gain(compiled, theta, train, config.reach_check_offset, config.reach_check_roi)
            total -= config.reach_check_weight * len(train) * (gain or 0.0)
        return total

    bo = maximize_ucb(objective, low, high, x0, BOConfig(budget=config.bo_budget,
                                                         initial_points=config.bo_initial_points,
                                                         beta=config.bo_beta, seed=seed))
    record.bo_evaluations = bo.evaluations
    record.bo_failures = len(bo.failures)
    if not math.isfinite(bo.best_value):
        record.error = "every θ failed: " + (bo.failures[0] if bo.failures else "no evaluation")
        record.seconds = time.perf_counter() - t0
        return record
    # The finish rule (module docstring): of the θ evaluated, the best among those most demos finish with.
    evaluated = [(finished_at[np.asarray(x, dtype=float).tobytes()], v, x)
                 for x, v in zip(bo.xs, bo.values, strict=True) if math.isfinite(v)]
    best_x = max(evaluated, key=lambda e: (e[0], e[1]))[2]
    # Clip to the declared bounds: the GP works in a unit cube and floating point can step outside.
    record.theta = {n: float(np.clip(v, program.parameter(n).low, program.parameter(n).high))
                    for n, v in zip(names, best_x, strict=True)}
    try:
        record.train, train_curves = evaluate(compiled, record.theta, train, config.gamma, config.weights)
        record.val, val_curves = evaluate(compiled, record.theta, val, config.gamma, config.weights)
        all_demos = [*train, *val]
        record.curves = [*train_curves, *val_curves]
        record.demo = surrogate_objective(
            [(p, s, d.labels) for (p, s), d in zip(record.curves, all_demos, strict=True)], config.gamma,
            config.weights)
        record.stages = stage_diagnostics(record.curves, [d.labels for d in all_demos], num_stages)
        record.value = record.demo.mean
        variants = [scaled_demos(all_demos, f) for f in config.invariance_scales]
        if config.invariance_late_start > 0:
            variants.append(late_start_demos(all_demos, config.invariance_late_start))
        if variants:
            record.invariance = float(np.mean([evaluate(compiled, record.theta, v, config.gamma, config.weights)[0].mean
                                               for v in variants]))
            record.value = 0.5 * (record.demo.mean + record.invariance)
        record.reach_gain = reach_gain(compiled, record.theta, all_demos, config.reach_check_offset,
                                       config.reach_check_roi)
        if record.reach_gain is not None and config.reach_check_weight > 0:
            record.value -= config.reach_check_weight * record.reach_gain
        record.finished = finished_share(record.curves, all_demos)
        record.setback = mean_setback(record.curves, config.setback_window)
        if config.setback_weight > 0:
            record.value -= config.setback_weight * record.setback
    except (ProgramError, ValueError) as exc:
        record.error = f"fails at θ*: {exc}"
        record.value = -math.inf
    record.seconds = time.perf_counter() - t0
    return record


def run_search(proposer: Proposer, spec: TaskSpec, train: Sequence[LabelledDemo], val: Sequence[LabelledDemo],
               config: SearchConfig | None = None, progress: bool = True,
               log: Callable[[str], None] | None = None) -> SearchResult:
    """Algorithm 1 (module docstring); SearchError when no candidate at all could be scored."""
    from tqdm import tqdm

    config = config or SearchConfig()
    if not train or not val:
        raise SearchError("the search needs at least one training and one validation demo")
    rng = np.random.default_rng(config.seed)
    language, primitives = describe_language(), describe_primitives()
    history: list[CandidateRecord] = []
    best: CandidateRecord | None = None
    best_per_iteration: list[float] = []
    all_stats: list[ProposalStats] = []
    seen: set[str] = set()
    t_start = time.perf_counter()
    for it in range(config.iterations):
        reflection = [c.scored() for c in _top(history, config.top_m, config)]
        context = ProposalContext(spec=spec, language=language, primitives=primitives, iteration=it,
                                  reflection=reflection, seen_sources=frozenset(seen))
        programs, stats = proposer.propose(context, config.candidates, rng)
        all_stats.append(stats)
        if log is not None and (stats.invalid or stats.returned < stats.requested):
            log(f"iteration {it + 1}: proposer returned {stats.returned}/{stats.requested} programs "
                f"({stats.invalid} invalid{': ' + stats.reasons[-1] if stats.reasons else ''})")
        bar = tqdm(programs, desc=f"iteration {it + 1}/{config.iterations}", unit="candidate", disable=not progress,
                   leave=True)
        for n, program in enumerate(bar):
            seen.add(program.source)
            record = _inner_loop(program, it, train, val, config, spec.num_stages,
                                 seed=config.seed * 1000 + it * 100 + n)
            history.append(record)
            if math.isfinite(record.value) and (best is None or _rank(record, config) > _rank(best, config)):
                best = record
            if best is not None:
                bar.set_postfix(best=f"{best.value:.3f}", last=f"{record.value:.3f}")
        best_per_iteration.append(best.value if best is not None else -math.inf)
        if log is not None and best is not None:
            log(f"iteration {it + 1}: best J per demo {best.value:.3f} ({best.program.name}: "
                f"{best.program.description})")
    if best is None:
        errors = "; ".join(sorted({r.error for r in history if r.error})[:3])
        raise SearchError(f"no candidate could be scored ({len(history)} tried): {errors}")
    return SearchResult(best=best, history=history, best_per_iteration=best_per_iteration, proposal_stats=all_stats,
                        seconds=time.perf_counter() - t_start)


def passes_reach_gate(record: CandidateRecord, config: SearchConfig) -> bool:
    """Whether the candidate's reach check stays within ``reach_check_max`` (no check measured: it passes)."""
    return record.reach_gain is None or record.reach_gain <= config.reach_check_max


def _rank(record: CandidateRecord, config: SearchConfig) -> tuple[bool, float]:
    """The selection order: candidates within the reach gate first, then by selection value."""
    return passes_reach_gate(record, config), record.value


def _top(history: Sequence[CandidateRecord], m: int, config: SearchConfig) -> list[CandidateRecord]:
    """The reflection set: the m best in the selection's order (within the reach gate first).

    By value alone, candidates the selection will never choose crowd out those it would, and the
    proposer spends its rounds mutating them (measured on peg_insert: all three were reaches to
    17 cm, reach gain 0.60, and the one within the gate that won had a nonsense insert stage that no
    round refined).
    """
    ok = [r for r in history if math.isfinite(r.value)]
    return sorted(ok, key=lambda r: _rank(r, config), reverse=True)[:m]
