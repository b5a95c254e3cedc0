"""The offline symbolic proposer: a program search over flow features, driven by the demos and reflection.

It implements :class:`~flora.learning.proposer.Proposer` — the same protocol as the LLM proposer —
without any model: it needs the task spec (RoI names, number of subtasks), the labelled training
demonstrations and, from the second iteration on, the reflection set of the search. Nothing in it
is specific to a task; a spec it has never seen works the same way.

Iteration 0 (data-driven initial proposals)
    Every feature of the grammar (:mod:`flora.learning.grammar`) is computed on every training
    frame. For each labelled stage segment the *progress* candidates are the features that change
    monotonically in time within the segment, in the same direction in every demo, by much more
    than their frame-to-frame jitter (mean within-segment Spearman ρ × a signal-to-noise factor);
    the *gate* candidates are the threshold conditions that best separate the segment from the
    previous one (balanced accuracy, threshold at the middle of the best interval, so it has the
    most margin), next to the two normalised gates — "the previous stage's progress is above θ" and
    "this stage's own progress is above θ" — which do not depend on where things started or on
    object size. A term starts at the first-frame value of its feature unless the data show the
    stage begins elsewhere (a lowering that starts from the lifted height: a tuned start).
    The spec's own words weigh in: a feature of the RoIs a subtask's name or description mentions
    ranks above one of other RoIs (``reach_handle: move the gripper to the handle`` favours
    gripper–handle relations over, say, the box's own rotation, which may drift in the demos too).
    The first candidates combine the best of each, under each composition; the rest swap in
    runners-up.
Later iterations (reflection-driven mutation and recombination)
    The parents are the top-m candidates of the reflection set (better ranks more often). The
    per-stage scores the search reports for each (``stage_acc/k``: stage accuracy on frames labelled
    k; ``within_prog/k``: Spearman of p_t against time inside segment k) pick *which* stage to
    change, with weakness as the weight: a stage whose frames are misclassified gets its gate
    changed (another ranked feature, a normalised gate, re-paired RoIs, the comparison flipped,
    made relative to the first frame, a second condition added or dropped), a stage whose
    potential is not monotone gets its progress term changed (another feature, re-paired RoIs,
    the start tuned or anchored to the first frame, a second feature averaged in or dropped).
    Sometimes the composition changes; recombination splices stage blocks of two parents.

Parameter bounds come from the training data: gates within the range of values seen (a gate on a
change since the first frame never below twice the tracking noise, a normalised gate within
[0.1, 0.95]), goals and starts within the values seen (a goal beyond them would keep a finished
stage's progress short of 1). The BO inner loop tunes θ within them.

Every proposal is rendered to program TEXT and checked by the sandbox (``validate_program``)
before it is returned — the same path an LLM reply takes.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from flora.eval.metrics import spearman
from flora.learning.dataset import Demo
from flora.learning.grammar import (
    BLENDS,
    COMPOSITIONS,
    FEATURE_KINDS,
    Condition,
    Feature,
    Gate,
    Genome,
    ParameterBounds,
    StageBlock,
    Term,
    TermPart,
    enumerate_features,
    gate_param,
    goal_param,
    render,
    start_param,
)
from flora.learning.proposer import ProposalContext, ProposalStats, ScoredCandidate
from flora.learning.task_spec import TaskSpec
from flora.potential import PotentialProgram, ProgramError, validate_program

__all__ = ["FeatureTable", "GateCandidate", "SymbolicConfig", "SymbolicProposer", "TermCandidate"]

# A relation between two RoIs is best measured whole: one axis of it (how much lower, how far
# apart horizontally) follows the demonstrator's path — descend, then approach — more than the
# task, and ranks a little lower as a progress term (gates are not affected).
_KIND_PRIOR = {"vertical_offset": 0.9, "horizontal_distance": 0.9}

# Changes of about these sizes are tracking noise, not progress (metres, radians).
_NOISE = {"m": 0.005, "rad": 0.05}


@dataclass(frozen=True)
class SymbolicConfig:
    """Settings of the symbolic proposer."""

    kinds: tuple[str, ...] = tuple(FEATURE_KINDS)
    """Feature families the grammar may use (default: all of them)."""
    blends: tuple[str, ...] = ("staged",)
    """How stage terms combine into p (grammar ``BLENDS``). Default: only ``staged`` — (stage + within)/K
    keeps every state of a later stage above every state of an earlier one, so the potential of a
    failed episode is ordered by the stage it reached; ``additive`` (the mean of all terms) scores
    smoother on the demos but mixes in the tracking noise of terms of stages not reached."""
    alternatives: int = 6
    """Ranked candidates kept per stage for terms and for gates (what mutation draws from first)."""
    explore: float = 0.15
    """Probability that a mutation draws any feature of the grammar instead of a ranked candidate."""
    recombination: float = 0.3
    """Share of proposals (from the second iteration) made by splicing two parents."""
    max_attempts: int = 60
    """Tries per requested proposal before giving up on finding a new, valid program."""

    def __post_init__(self) -> None:
        unknown = set(self.blends) - set(BLENDS)
        if not self.blends or unknown:
            raise ValueError(f"blends must be a non-empty subset of {BLENDS}, got {self.blends}")


@dataclass(frozen=True)
class TermCandidate:
    feature: Feature
    score: float
    rho: float


@dataclass(frozen=True)
class GateCandidate:
    condition: Condition
    score: float
    threshold: float


class FeatureTable:
    """Every grammar feature on every frame of the labelled training demos, with per-stage statistics."""

    def __init__(self, spec: TaskSpec, demos: Sequence[Demo], labels: Sequence[np.ndarray],
                 kinds: Sequence[str]) -> None:
        if not demos:
            raise ValueError("the symbolic proposer needs at least one labelled training demo")
        self.spec = spec
        self.features = enumerate_features(spec.rois, kinds)
        self.labels = [np.asarray(lab, dtype=np.int64) for lab in labels]
        self.values: list[np.ndarray] = []  # per demo: (T, F)
        self.initial: list[np.ndarray] = []  # per demo: (F,) value at o_0 (0 for relative kinds)
        for d in demos:
            o_0 = d.flows[0]
            table = np.array([[f.value(o_t, o_0) for f in self.features] for o_t in d.flows], dtype=np.float64)
            table[~np.isfinite(table)] = 0.0
            self.values.append(table)
            self.initial.append(table[0].copy())
        self.index = {f: i for i, f in enumerate(self.features)}

    def column(self, feature: Feature, relative: bool = False) -> list[np.ndarray]:
        i = self.index[feature]
        return [v[:, i] - (ini[i] if relative else 0.0) for v, ini in zip(self.values, self.initial, strict=True)]

    def segments(self, stage: int) -> list[tuple[int, int, int]]:
        """(demo, first, last+1) of every contiguous run labelled ``stage``."""
        out = []
        for d, lab in enumerate(self.labels):
            idx = np.flatnonzero(lab == stage)
            if len(idx):
                out.append((d, int(idx[0]), int(idx[-1]) + 1))
        return out

    def pooled(self, feature: Feature) -> np.ndarray:
        return np.concatenate(self.column(feature))


def _best_threshold(values: np.ndarray, positive: np.ndarray) -> tuple[float, float]:
    """(balanced accuracy, threshold) of the best rule ``value > threshold`` ⇒ positive.

    The threshold is the middle of the widest run of equally good cut points, for margin.
    """
    p, n = int(positive.sum()), int((~positive).sum())
    if p == 0 or n == 0:
        return 0.5, float(np.median(values))
    order = np.argsort(values, kind="stable")
    v, y = values[order], positive[order]
    # Cut after position i (i = -1 .. len-1): predicted positive are the values above the cut.
    neg_below = np.concatenate([[0], np.cumsum(~y)])
    pos_below = np.concatenate([[0], np.cumsum(y)])
    acc = 0.5 * ((p - pos_below) / p + neg_below / n)
    # Only cut between distinct values (a cut inside a tie is not a threshold).
    valid = np.concatenate([[True], v[1:] != v[:-1], [True]])
    acc = np.where(valid, acc, -1.0)
    best = float(acc.max())
    cuts = np.flatnonzero(acc >= best - 1e-9)
    # The widest gap among the best cuts gives the most margin.
    lo = np.where(cuts > 0, v[np.clip(cuts - 1, 0, len(v) - 1)], v[0] - 1e-3)
    hi = np.where(cuts < len(v), v[np.clip(cuts, 0, len(v) - 1)], v[-1] + 1e-3)
    j = int(np.argmax(hi - lo))
    return best, float(0.5 * (lo[j] + hi[j]))


class SymbolicProposer:
    """Program search over the flow-feature grammar (module docstring); implements ``Proposer``."""

    name = "symbolic"

    def __init__(self, spec: TaskSpec, demos: Sequence[Demo], labels: Sequence[np.ndarray],
                 config: SymbolicConfig | None = None) -> None:
        self.spec = spec
        self.config = config or SymbolicConfig()
        self.table = FeatureTable(spec, demos, labels, self.config.kinds)
        self.term_ranking = [self._rank_terms(k) for k in range(spec.num_stages)]
        self._holding = [self._holds(k) for k in range(spec.num_stages)]  # fixed by the data: asked per mutation
        self.gate_ranking: list[list[GateCandidate]] = [[]] + [self._rank_gates(k) for k in
                                                               range(1, spec.num_stages)]
        self._genomes: dict[str, Genome] = {}
        self._count = 0

    # --- analysis of the training data -------------------------------------------------------------
    def _mentions(self, stage: int) -> set[str]:
        """RoIs named in a subtask's name or description (the spec's own words tie stages to RoIs)."""
        sub = self.spec.subtasks[stage]
        words = set(re.findall(r"[a-z0-9]+", f"{sub.name} {sub.description}".lower().replace("_", " ")))
        return {r for r in self.spec.rois if r.lower() in words or f"{r.lower()}s" in words}

    def _prior(self, feature: Feature, mentioned: set[str], floor: float) -> float:
        """1 for a feature of exactly the RoIs the stage mentions, down to ``floor`` for none of them."""
        if not mentioned:
            return 1.0
        rois = set(feature.rois)
        return floor + (1.0 - floor) * len(rois & mentioned) / max(len(rois), len(mentioned))

    def _rank_terms(self, stage: int) -> list[TermCandidate]:
        segs = [s for s in self.table.segments(stage) if s[2] - s[1] >= 3]
        if not segs:
            return []
        mentioned = self._mentions(stage)
        out = []
        for f in self.table.features:
            col = self.table.column(f)
            rhos, snrs = [], []
            for d, a, b in segs:
                v = col[d][a:b]
                rhos.append(spearman(v, np.arange(b - a, dtype=np.float64)))
                # Frame-to-frame jitter from second differences (a smooth trend has almost none; white
                # noise of std σ gives std √6·σ), so a feature that changes by jumps ranks low.
                jitter = 1.4826 * float(np.median(np.abs(np.diff(v, 2)))) / np.sqrt(6.0) if b - a >= 4 else 0.0
                snrs.append(abs(float(v[-1] - v[0])) / (jitter * np.sqrt(b - a) + _NOISE[f.spec.unit]))
            rho = float(np.mean(rhos))
            if np.sign(rhos).tolist().count(np.sign(rho)) < len(rhos):  # not the same direction in every demo
                rho *= 0.5
            score = (abs(rho) * min(1.0, float(np.median(snrs))) * self._prior(f, mentioned, 0.4)
                     * _KIND_PRIOR.get(f.kind, 1.0))
            out.append(TermCandidate(f, score, rho))
        out.sort(key=lambda c: -c.score)
        return out[: max(self.config.alternatives * 3, 12)]

    def _progress_series(self, stage: int, part: TermPart) -> list[np.ndarray]:
        """Per demo, ``progress(feature, start, goal)`` of a term part at its data-driven defaults."""
        col = self.table.column(part.feature)
        goal = self._part_defaults(stage, part)
        out = []
        for v in col:
            start = v[0] if part.anchor == "initial" else goal[1]
            span = goal[0] - start
            out.append(np.ones_like(v) if span == 0 else np.clip((v - start) / span, 0.0, 1.0))
        return out

    def _condition_values(self, stage: int, cond: Condition, genome: Genome | None) -> list[np.ndarray]:
        if cond.kind == "threshold":
            assert cond.feature is not None
            return self.table.column(cond.feature, relative=cond.relative)
        if genome is None:
            raise ValueError(f"a {cond.kind!r} condition is defined by the genome's terms")
        src = stage - 1 if cond.kind == "done" else stage
        return self._progress_series(src, genome.blocks[src].term.parts[0])

    def _condition_stats(self, stage: int, cond: Condition, genome: Genome | None = None) -> tuple[
            float, float, np.ndarray]:
        """(balanced accuracy, threshold, pooled values) of ``cond`` separating stage from stage-1 frames."""
        col = self._condition_values(stage, cond, genome)
        vals, pos = [], []
        for v, lab in zip(col, self.table.labels, strict=True):
            keep = (lab == stage) | (lab == stage - 1)
            vals.append(v[keep])
            pos.append(lab[keep] == stage)
        values, positive = np.concatenate(vals), np.concatenate(pos)
        sign = 1.0 if cond.op == ">" else -1.0
        acc, thr = _best_threshold(sign * values, positive)
        return acc, sign * thr, np.concatenate(col)

    def _rank_gates(self, stage: int) -> list[GateCandidate]:
        mentioned = self._mentions(stage - 1) | self._mentions(stage)
        out = []
        for f in self.table.features:
            prior = self._prior(f, mentioned, 0.7)
            for relative in ((False,) if f.relative else (False, True)):
                for op in (">", "<"):
                    cond = Condition(f, op, relative)
                    acc, thr, _ = self._condition_stats(stage, cond)
                    out.append(GateCandidate(cond, acc * prior, thr))
        out.sort(key=lambda c: -c.score)
        # One entry per feature (its best op/relative), so runners-up are different quantities.
        seen, unique = set(), []
        for c in out:
            if c.condition.feature not in seen:
                seen.add(c.condition.feature)
                unique.append(c)
        return unique[: max(self.config.alternatives * 3, 12)]

    # --- parameter bounds from the data --------------------------------------------------------------
    def _part_defaults(self, stage: int, part: TermPart) -> tuple[float, float]:
        """(goal, start) warm starts of a term part: medians of its values at the end and the start
        of the stage's labelled segments (of the demos' ends when the stage was never labelled)."""
        col = self.table.column(part.feature)
        segs = self.table.segments(stage)
        if segs:
            ends = [col[d][e - 1] for d, _, e in segs]
            starts = [col[d][s] for d, s, _ in segs]
        else:
            ends, starts = [c[-1] for c in col], [c[0] for c in col]
        return float(np.median(ends)), float(np.median(starts))

    def _condition_bounds(self, genome: Genome, stage: int, cond: Condition) -> ParameterBounds:
        """Bounds of the θ of one gate condition of ``stage`` in ``genome``, from the data."""
        _, thr, pooled = self._condition_stats(stage, cond, genome)
        if cond.kind != "threshold":  # a progress in [0, 1]; the ends are excluded for the same reason
            return ParameterBounds(0.1, 0.95, float(np.clip(thr, 0.1, 0.95)))
        bounds = _range_bounds(pooled, thr, 0.1)
        assert cond.feature is not None
        read_at_start = genome.composition == "latest" or stage == 1  # a gate evaluated at t = 0
        if cond.relative or cond.feature.relative:
            return self._clear_of_jitter(cond, bounds, thr, at_start=read_at_start)
        if read_at_start:
            return self._closed_at_start(cond, bounds)
        return bounds

    def _opens_on_demos(self, genome: Genome, stage: int, conditions: Sequence[Condition]) -> bool:
        """Whether a gate of these conditions, each at the most permissive θ its bounds allow, holds
        on any demo frame labelled ``stage`` (True when no frame is: nothing to judge by).

        The bounds keep a change gate out of the tracking noise and an absolute gate shut at t = 0,
        and a condition the data separate only inside that band is left with no θ that opens it;
        two conditions may also never hold together. Measured on Meta-World (session 19):
        button-press-topdown's "latest" last gate, ``Δvertical_offset(gripper, target) < θ``,
        separates the press at θ ≈ +9 cm (the hand comes down to +8 cm over its start after rising
        20), which holds at t = 0, so θ was held below −1 cm: no demo ever entered the last stage
        and 5 of 10 random-policy trajectories did.
        """
        segs = self.table.segments(stage)
        if not segs:
            return True
        holds = np.ones(sum(e - a for _, a, e in segs), dtype=bool)
        for cond in conditions:
            bounds = self._condition_bounds(genome, stage, cond)
            col = self._condition_values(stage, cond, genome)
            values = np.concatenate([col[d][a:e] for d, a, e in segs])
            holds &= values < bounds.high if cond.op == "<" else values > bounds.low
        return bool(holds.any())

    def _without_dead_gates(self, genome: Genome) -> Genome:
        """``genome`` with every gate that cannot open on a demo (:meth:`_opens_on_demos`) cut to the
        best-scoring of its conditions that can, or else replaced by the best-scoring condition of that stage that can;
        a gate left with none is kept."""
        for k, b in enumerate(genome.blocks):
            if b.gate is None or self._opens_on_demos(genome, k, b.gate.conditions):
                continue
            alive = sorted((c for c in b.gate.conditions if self._opens_on_demos(genome, k, (c,))),
                           key=lambda c: -self._condition_stats(k, c, genome)[0])
            if not alive:
                alive = [c for _, c in self._gate_options(k, genome)
                         if c not in b.gate.conditions and self._opens_on_demos(genome, k, (c,))][:1]
                if not alive:
                    continue
            genome = genome.with_block(k, replace(b, gate=Gate((alive[0],))), label=genome.label)
        return genome

    def _bounds(self, genome: Genome) -> dict[str, ParameterBounds]:
        out: dict[str, ParameterBounds] = {}
        for k, b in enumerate(genome.blocks):
            if b.gate is not None:
                for j, c in enumerate(b.gate.conditions):
                    out[gate_param(k, j)] = self._condition_bounds(genome, k, c)
            for j, part in enumerate(b.term.parts):
                pooled = np.concatenate(self.table.column(part.feature))
                goal, start = self._part_defaults(k, part)
                # No margin beyond the values seen: a goal the feature never reaches keeps p_t from
                # plateauing (J's C_prog and C_pbrs like that) but leaves a finished stage's progress
                # short of 1, so a successful episode would not end at the top of the potential.
                out[goal_param(k, j)] = _range_bounds(pooled, goal, 0.0)
                if part.anchor == "fixed":
                    out[start_param(k, j)] = _range_bounds(pooled, start, 0.0)
        return out

    @staticmethod
    def _clear_of_jitter(cond: Condition, bounds: ParameterBounds, threshold: float,
                         at_start: bool) -> ParameterBounds:
        """``bounds`` of a gate on a change since the first frame, kept at least twice the tracking
        noise away from no change, or the gate opens on jitter alone (it would pass the demos and
        fail elsewhere).

        A gate read at t = 0 (every gate of a "latest" program, a cascade's first), where the change
        is 0, must ask for more than noise in its own direction. A cascade's later gate is read only
        once the earlier stages hold, and may ask for less change than the motion it follows; only
        the band around 0 is kept out, on the side where the data put the threshold. Measured on
        peg_insert (session 13, before this rule): the last gate, ``Δvertical_offset(peg, fixture) <
        θ``, separates the inserted peg (+2.7 cm over its start: in the hole, after the carry's +8 cm)
        at θ ≈ +3 cm, but was held below −1 cm, so no episode ever reached the last stage.
        """
        assert cond.feature is not None
        floor = 2.0 * _NOISE[cond.feature.spec.unit]
        above = cond.op == ">" if at_start else threshold >= 0.0
        if above:
            return replace(bounds, low=max(bounds.low, floor)).clamp()
        return replace(bounds, high=min(bounds.high, -floor)).clamp()

    def _closed_at_start(self, cond: Condition, bounds: ParameterBounds) -> ParameterBounds:
        """``bounds`` of an absolute threshold moved so the gate is shut at every demo's first frame
        by at least twice the tracking noise — the same floor a change since the first frame gets.

        Only gates evaluated at t = 0 need it (every gate of a "latest" program, the first of a
        cascade). Why: a threshold that sits just past where the demos start opens on whatever shifts
        the starting value a little. Measured on Meta-World drawer-open, object shift (generator
        version 7, session 10, before this rule): the search gated the pull stage on
        ``vertical_offset(object, target) < θ`` with θ = −1.2 cm, 5 mm under the lowest of the demos'
        first frames (−0.7 … +0.2 cm); the resized drawer's episodes start at −1.0 … −3.6 cm, so 7 of
        10 successful ones began in the pull stage (process alignment 0.40; 0.99 with the rule).
        """
        assert cond.feature is not None
        start = np.array([c[0] for c in self.table.column(cond.feature)])
        floor = 2.0 * _NOISE[cond.feature.spec.unit]
        if cond.op == "<":
            high = min(bounds.high, float(start.min()) - floor)
            return ParameterBounds(min(bounds.low, high), high, bounds.default).clamp()
        low = max(bounds.low, float(start.max()) + floor)
        return ParameterBounds(low, max(bounds.high, low), bounds.default).clamp()

    def _gate_options(self, stage: int, genome: Genome) -> list[tuple[float, Condition]]:
        """(score, condition) of the normalised conditions and the top-ranked threshold ones for a stage.

        The normalised ``done``/``started`` conditions get no prior penalty: they are invariant to
        the start configuration and the objects' size by construction.
        """
        out = []
        for kind in ("done", "started"):
            cond = Condition(kind=kind)
            out.append((self._condition_stats(stage, cond, genome)[0], cond))
        out.extend((c.score, c.condition) for c in self.gate_ranking[stage][: self.config.alternatives])
        out.sort(key=lambda sc: -sc[0])
        return out

    # --- building genomes --------------------------------------------------------------------------
    def _anchor_for(self, stage: int, f: Feature) -> str:
        """``initial`` when the stage starts where the episode started (the feature has not moved
        before the stage), else ``fixed`` — e.g. a lowering that starts from the lifted height."""
        if not self.table.segments(stage) or stage == 0 or not self._moves_in_stage(stage, f):
            return "initial"
        end, start = self._part_defaults(stage, TermPart(f, "fixed"))
        first = np.median([c[0] for c in self.table.column(f)])
        return "initial" if abs(start - first) <= 0.25 * abs(end - start) + _NOISE[f.spec.unit] else "fixed"

    def _moves_in_stage(self, stage: int, f: Feature) -> bool:
        """Whether ``f`` changes by more than tracking noise across the stage's labelled segments.

        A stage it does not move in (a last "opened" or "in the bin" stage that only holds) has its
        data-driven start equal to its goal, so a term with a fixed start there is a step: 0 until the
        demos' final value is reached, 1 after. Measured on box_open (session 9): the last stage's
        start and goal were both the demos' 16.0 cm of handle travel, and a successful test episode
        whose lid opened a little less ended at potential 0.66, not 1.0. Such a term counts from the
        first frame instead, so the stage's progress is its share of the whole motion.
        """
        goal, start = self._part_defaults(stage, TermPart(f, "fixed"))
        return abs(goal - start) > _NOISE[f.spec.unit]

    def _holds(self, stage: int) -> bool:
        """Whether no top-ranked progress feature of ``stage`` moves in it (``_moves_in_stage``)."""
        ranking = self.term_ranking[stage][: self.config.alternatives]
        return bool(ranking) and stage > 0 and bool(self.term_ranking[stage - 1]) and not any(
            self._moves_in_stage(stage, c.feature) for c in ranking)

    def _progress_ranking(self, stage: int) -> list[TermCandidate]:
        """The features a stage's progress terms are drawn from. A stage that only holds ranks its own
        on jitter, and J cannot tell them apart (session 10, box_open: a mutation made "opened" read
        the static box's displacement); its progress is the motion that brought it about, the
        previous stage's features, counted from the first frame."""
        return self.term_ranking[stage - 1] if self._holding[stage] else self.term_ranking[stage]

    def _term_for(self, stage: int, pick: int = 0) -> Term:
        ranking = self._progress_ranking(stage)
        f: Feature | None = None
        if ranking:
            f = ranking[min(pick, len(ranking) - 1)].feature
        elif stage > 0 and self.gate_ranking[stage]:  # a stage too short to show progress: its gate feature
            f = self.gate_ranking[stage][min(pick, len(self.gate_ranking[stage]) - 1)].condition.feature
        if f is None and stage > 0 and self.term_ranking[stage - 1]:
            f = self.term_ranking[stage - 1][0].feature
        if f is None:
            f = self.table.features[0]
        return Term((TermPart(f, self._anchor_for(stage, f)),))

    def _gate_for(self, stage: int, pick: int = 0) -> Gate:
        ranking = self.gate_ranking[stage]
        return Gate((ranking[min(pick, len(ranking) - 1)].condition,))

    def _initial(self, variant: int, rng: np.random.Generator) -> Genome:
        k_total = self.spec.num_stages
        names = [s.name for s in self.spec.subtasks]
        composition = COMPOSITIONS[variant % len(COMPOSITIONS)]
        blends = self.config.blends
        blend = blends[0] if variant < 2 * len(COMPOSITIONS) or rng.random() < 0.7 else blends[
            int(rng.integers(len(blends)))]
        # The first candidates use the top-ranked term everywhere; then runners-up appear.
        terms = [self._term_for(k, 0 if variant < 4 else int(rng.integers(0, min(3, self.config.alternatives))))
                 for k in range(k_total)]
        placeholder = Gate((Condition(kind="done"),))
        genome = Genome(tuple(StageBlock(names[k], terms[k], None if k == 0 else placeholder) for k in range(k_total)),
                        composition, blend, label=f"initial #{variant}")
        for k in range(1, k_total):
            options = self._gate_options(k, genome)
            if variant in (0, 1):  # the best-scoring gate of each stage
                cond = options[0][1]
            elif variant in (2, 3):  # the best plain threshold (a different kind of structure)
                cond = self._gate_for(k, 0).conditions[0]
            else:
                cond = options[int(rng.integers(0, min(3, len(options))))][1]
            genome = genome.with_block(k, replace(genome.blocks[k], gate=Gate((cond,))))
        if variant == 2 and "additive" in blends:
            genome = replace(genome, blend="additive")
        return genome

    # --- mutation and recombination ----------------------------------------------------------------
    def _random_feature(self, rng: np.random.Generator, like: Feature | None = None) -> Feature:
        pool = self.table.features
        if like is not None and rng.random() < 0.5:  # same quantity, other RoIs ("re-pair")
            same = [f for f in pool if f.kind == like.kind and f != like]
            if same:
                return same[int(rng.integers(len(same)))]
        return pool[int(rng.integers(len(pool)))]

    def _ranked(self, ranking: Sequence[object], rng: np.random.Generator) -> int:
        n = min(len(ranking), self.config.alternatives)
        weights = 1.0 / (1.0 + np.arange(n))
        return int(rng.choice(n, p=weights / weights.sum()))

    def _mutate_term(self, stage: int, term: Term, rng: np.random.Generator) -> Term:
        parts = list(term.parts)
        op = rng.choice(["swap", "repair", "anchor", "second"], p=[0.45, 0.2, 0.15, 0.2])
        if op == "repair" and self._holding[stage]:
            op = "swap"  # another RoI's same quantity is as still as the rest there: J cannot judge it
        j = int(rng.integers(len(parts)))
        if op == "swap":
            ranking = self._progress_ranking(stage)
            if ranking and (self._holding[stage] or rng.random() > self.config.explore):
                f = ranking[self._ranked(ranking, rng)].feature
            else:
                f = self._random_feature(rng)
            parts[j] = TermPart(f, self._anchor_for(stage, f))
        elif op == "repair":
            f = self._random_feature(rng, parts[j].feature)
            parts[j] = TermPart(f, self._anchor_for(stage, f))
        elif op == "anchor" and stage > 0 and self._moves_in_stage(stage, parts[j].feature):
            # The first stage starts at the first frame, and a stage the feature holds still in would
            # make a fixed start a step (``_moves_in_stage``): both stay "initial".
            parts[j] = TermPart(parts[j].feature, "fixed" if parts[j].anchor == "initial" else "initial")
        elif len(parts) == 2:
            parts.pop(j)
        else:
            ranking = self._progress_ranking(stage)
            f = ranking[self._ranked(ranking, rng)].feature if ranking else self._random_feature(rng)
            if f != parts[0].feature:
                parts.append(TermPart(f, self._anchor_for(stage, f)))
        return Term(tuple(parts))

    def _mutate_gate(self, stage: int, genome: Genome, rng: np.random.Generator) -> Gate:
        gate = genome.blocks[stage].gate
        assert gate is not None
        conds = list(gate.conditions)
        op = rng.choice(["swap", "normalised", "repair", "flip", "relative", "second"],
                        p=[0.3, 0.15, 0.15, 0.1, 0.1, 0.2])
        j = int(rng.integers(len(conds)))
        c = conds[j]
        if c.feature is None and op in ("repair", "flip", "relative"):
            op = "swap"  # nothing to re-pair or flip in a normalised condition
        if op == "normalised":
            kinds = [k for k in ("done", "started") if k != c.kind]
            conds[j] = Condition(kind=kinds[int(rng.integers(len(kinds)))])
        elif op == "swap":
            ranking = self.gate_ranking[stage]
            if ranking and rng.random() > self.config.explore:
                conds[j] = ranking[self._ranked(ranking, rng)].condition
            else:
                f = self._random_feature(rng)
                conds[j] = self._best_orientation(stage, f)
        elif op == "repair":
            conds[j] = self._best_orientation(stage, self._random_feature(rng, c.feature))
        elif op == "flip":
            conds[j] = Condition(c.feature, "<" if c.op == ">" else ">", c.relative)
        elif op == "relative":
            conds[j] = Condition(c.feature, c.op, not c.relative)
        elif len(conds) == 2:
            conds.pop(j)
        else:
            options = self._gate_options(stage, genome)
            extra = options[self._ranked(options, rng)][1]
            if extra != c:
                conds.append(extra)
        return Gate(tuple(conds))

    def _best_orientation(self, stage: int, f: Feature | None) -> Condition:
        if f is None:
            f = self.table.features[0]
        best, best_acc = Condition(f, ">"), -1.0
        for relative in ((False,) if f.relative else (False, True)):
            for op in (">", "<"):
                cond = Condition(f, op, relative)
                acc = self._condition_stats(stage, cond)[0]
                if acc > best_acc:
                    best, best_acc = cond, acc
        return best

    def _mutate(self, parent: Genome, scores: ScoredCandidate | None, rng: np.random.Generator) -> Genome:
        k_total = parent.num_stages
        if rng.random() < 0.1:
            if rng.random() < 0.5:
                other = [c for c in COMPOSITIONS if c != parent.composition]
                return replace(parent, composition=other[0], label="composition changed")
            other_b = [b for b in self.config.blends if b != parent.blend]
            if other_b:
                return replace(parent, blend=other_b[0], label="blend changed")
            other = [c for c in COMPOSITIONS if c != parent.composition]
            return replace(parent, composition=other[0], label="composition changed")
        terms = scores.terms if scores is not None else {}
        weakness = np.array([
            (1.0 - float(terms.get(f"stage_acc/{k}", 0.5))) + 0.5 * (1.0 - max(0.0, float(terms.get(
                f"within_prog/{k}", 0.5)))) + 0.05 for k in range(k_total)
        ])
        stage = int(rng.choice(k_total, p=weakness / weakness.sum()))
        block = parent.blocks[stage]
        gate_weak = 1.0 - float(terms.get(f"stage_acc/{stage}", 0.5))
        term_weak = 1.0 - max(0.0, float(terms.get(f"within_prog/{stage}", 0.5)))
        change_gate = block.gate is not None and rng.random() < (gate_weak + 0.05) / (gate_weak + term_weak + 0.1)
        if change_gate:
            assert block.gate is not None
            new_block = replace(block, gate=self._mutate_gate(stage, parent, rng))
            what = "gate"
        else:
            new_block = replace(block, term=self._mutate_term(stage, block.term, rng))
            what = "progress term"
        return parent.with_block(stage, new_block, label=f"mutated the {what} of stage {stage}")

    @staticmethod
    def _recombine(a: Genome, b: Genome, rng: np.random.Generator) -> Genome:
        take = rng.random(a.num_stages) < 0.5
        if take.all() or not take.any():
            take[int(rng.integers(a.num_stages))] ^= True
        blocks = tuple(bb if t else ab for ab, bb, t in zip(a.blocks, b.blocks, take, strict=True))
        return Genome(blocks, a.composition, a.blend, label="recombined two parents")

    # --- the Proposer protocol -----------------------------------------------------------------------
    def genome_of(self, program: PotentialProgram) -> Genome | None:
        """The structure behind a program this proposer wrote (None for anyone else's)."""
        return self._genomes.get(program.source)

    def _finish(self, genome: Genome) -> PotentialProgram:
        genome = self._without_dead_gates(genome)
        genome = replace(genome, bounds=self._bounds(genome))
        self._count += 1
        program = render(genome, self.spec.task, f"{self.spec.task}_sym{self._count:03d}")
        validate_program(program)  # the sandbox's static check: the same as for an LLM reply
        self._genomes[program.source] = genome
        return program

    def propose(self, context: ProposalContext, k: int, rng: np.random.Generator) -> tuple[
            list[PotentialProgram], ProposalStats]:
        """Up to ``k`` new programs: data-driven at first, then mutations/recombinations of the reflection set."""
        stats = ProposalStats(requested=k)
        seen = set(context.seen_sources)
        parents = [(c, self._genomes[c.program.source]) for c in context.reflection
                   if c.program.source in self._genomes]
        out: list[PotentialProgram] = []
        attempts = 0
        variant = 0
        while len(out) < k and attempts < k * self.config.max_attempts:
            attempts += 1
            if not parents:
                genome = self._initial(variant, rng)
                variant += 1
            elif len(parents) >= 2 and rng.random() < self.config.recombination:
                i, j = rng.choice(len(parents), size=2, replace=False, p=_rank_weights(len(parents)))
                genome = self._recombine(parents[i][1], parents[j][1], rng)
            else:
                i = int(rng.choice(len(parents), p=_rank_weights(len(parents))))
                genome = self._mutate(parents[i][1], parents[i][0], rng)
                if rng.random() < 0.3:  # a second edit now and then, to leave local optima
                    genome = self._mutate(genome, parents[i][0], rng)
            try:
                program = self._finish(genome)
            except (ProgramError, ValueError) as exc:
                stats.invalid += 1
                stats.reasons.append(str(exc))
                continue
            if program.source in seen:
                continue
            seen.add(program.source)
            out.append(program)
        stats.returned = len(out)
        if len(out) < k:
            stats.reasons.append(f"found {len(out)} new programs in {attempts} attempts")
        return out, stats


def _rank_weights(n: int) -> np.ndarray:
    w = 1.0 / (1.0 + np.arange(n))
    return w / w.sum()


def _range_bounds(values: np.ndarray, default: float, margin: float) -> ParameterBounds:
    lo, hi = float(np.min(values)), float(np.max(values))
    span = max(hi - lo, 1e-3)
    return ParameterBounds(lo - margin * span, hi + margin * span, default).clamp()
