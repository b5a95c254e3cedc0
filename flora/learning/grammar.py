"""The grammar the symbolic proposer searches: typed flow features, stage blocks, program text.

A candidate potential is a :class:`Genome` — one :class:`StageBlock` per subtask of the task spec
plus a composition rule — and is *rendered* to the text of a
:class:`~flora.potential.PotentialProgram`, which then runs through the sandbox exactly like an
LLM's reply. Nothing here is task-specific: the features are built from the RoI names and the
blocks from the number of subtasks of whatever spec is given.

Features (:class:`Feature`) are the flow primitives applied to RoIs:

=====================  ==========================================================  ======
kind                   program text                                                unit
=====================  ==========================================================  ======
distance               ``distance(o, a, b)``                                       m
horizontal_distance    ``horizontal_distance(o, a, b)``                            m
min_distance           ``min_distance(o, a, b)``                                   m
vertical_offset        ``axis_offset(o, a, b, 'z')``  (a above b > 0)              m
height                 ``height(o, a)``                                            m
spread                 ``spread(o, a)``                                            m
height_change          ``height_change(o_t, o_0, a)``                              m
displacement           ``displacement_norm(o_t, o_0, a)``                          m
rotation               ``rotation_angle(o_t, o_0, a)``                             rad
twist_x/_y/_z          ``rotation_about_axis(o_t, o_0, a, axis)``                  rad
=====================  ==========================================================  ======

The first six read one frame (``o`` is ``o_t``, or ``o_0`` for the first-frame value); the rest
compare ``o_t`` with ``o_0`` and are 0 at t = 0 by definition.

A stage block has a *progress term* — how far the stage has got, in [0, 1]: the mean of one or
two ``progress(feature, start, goal)`` where ``start`` is the feature's first-frame value
(``anchor="initial"``, which makes the term independent of where things started) or a parameter
— and, for every stage after the first, an *entry gate*: one or two conditions, each a threshold
on a feature (optionally relative to its first-frame value) or a normalised test on a progress
term (the previous stage's progress above θ; this stage's own progress above θ). The composition
decides the stage:

* ``latest`` — the highest stage whose gate holds;
* ``cascade`` — stages in order, each gate checked only once the previous stage is reached;

and the potential: ``staged`` is ``stage_progress(stage, K, term of the current stage)`` =
(stage + within-stage progress) / K, so every state of stage k+1 is above every state of stage k;
``additive`` is the mean of all K terms, each computed on every frame (no dependence on the gates).

Every threshold, start and goal is a declared parameter θ with bounds from the data, tuned by the
BO inner loop.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.potential import ParameterSpec, PotentialProgram
from flora.potential import primitives as prim

__all__ = [
    "BLENDS",
    "COMPOSITIONS",
    "CONDITION_KINDS",
    "FEATURE_KINDS",
    "Condition",
    "Feature",
    "FeatureKind",
    "Gate",
    "Genome",
    "ParameterBounds",
    "StageBlock",
    "Term",
    "TermPart",
    "enumerate_features",
    "gate_param",
    "goal_param",
    "render",
    "start_param",
]

COMPOSITIONS = ("latest", "cascade")
BLENDS = ("staged", "additive")


@dataclass(frozen=True)
class FeatureKind:
    """One family of features: which primitive, how many RoIs, whether it compares with o_0."""

    name: str
    arity: int
    """1 (one RoI) or 2 (an ordered pair of RoIs)."""
    relative: bool
    """True when the primitive reads (o_t, o_0): 0 at the first frame by definition."""
    unit: str
    text: Callable[[str, tuple[str, ...]], str]
    """``text(frame, rois)`` → program expression; ``frame`` is ``"o_t"`` or ``"o_0"`` (single-frame kinds)."""
    value: Callable[[MotionFlow, MotionFlow, tuple[str, ...]], float]
    symmetric: bool = False
    """A pair kind whose value keeps (or only flips) its sign when the RoIs swap: one order is enumerated."""


def _q(name: str) -> str:
    return repr(str(name))


FEATURE_KINDS: dict[str, FeatureKind] = {
    k.name: k
    for k in (
        FeatureKind("distance", 2, False, "m", lambda o, r: f"distance({o}, {_q(r[0])}, {_q(r[1])})",
                    lambda t, z, r: prim.distance(t, *r), symmetric=True),
        FeatureKind("horizontal_distance", 2, False, "m",
                    lambda o, r: f"horizontal_distance({o}, {_q(r[0])}, {_q(r[1])})",
                    lambda t, z, r: prim.horizontal_distance(t, *r), symmetric=True),
        FeatureKind("min_distance", 2, False, "m", lambda o, r: f"min_distance({o}, {_q(r[0])}, {_q(r[1])})",
                    lambda t, z, r: prim.min_distance(t, *r), symmetric=True),
        # Antisymmetric (b above a is minus a above b): one order is enough, a gate's comparison flips.
        FeatureKind("vertical_offset", 2, False, "m", lambda o, r: f"axis_offset({o}, {_q(r[0])}, {_q(r[1])}, 'z')",
                    lambda t, z, r: prim.axis_offset(t, r[0], r[1], "z"), symmetric=True),
        FeatureKind("height", 1, False, "m", lambda o, r: f"height({o}, {_q(r[0])})",
                    lambda t, z, r: prim.height(t, r[0])),
        FeatureKind("spread", 1, False, "m", lambda o, r: f"spread({o}, {_q(r[0])})",
                    lambda t, z, r: prim.spread(t, r[0])),
        FeatureKind("height_change", 1, True, "m", lambda o, r: f"height_change(o_t, o_0, {_q(r[0])})",
                    lambda t, z, r: prim.height_change(t, z, r[0])),
        FeatureKind("displacement", 1, True, "m", lambda o, r: f"displacement_norm(o_t, o_0, {_q(r[0])})",
                    lambda t, z, r: prim.displacement_norm(t, z, r[0])),
        FeatureKind("rotation", 1, True, "rad", lambda o, r: f"rotation_angle(o_t, o_0, {_q(r[0])})",
                    lambda t, z, r: prim.rotation_angle(t, z, r[0])),
        *(
            FeatureKind(f"twist_{ax}", 1, True, "rad",
                        lambda o, r, ax=ax: f"rotation_about_axis(o_t, o_0, {_q(r[0])}, '{ax}')",
                        lambda t, z, r, ax=ax: prim.rotation_about_axis(t, z, r[0], ax))
            for ax in ("x", "y", "z")
        ),
    )
}
"""Every feature family of the grammar, by name (module docstring)."""


@dataclass(frozen=True)
class Feature:
    """A named quantity of the flow: a kind applied to one RoI or an ordered pair."""

    kind: str
    rois: tuple[str, ...]

    def __post_init__(self) -> None:
        k = FEATURE_KINDS.get(self.kind)
        if k is None:
            raise ValueError(f"unknown feature kind {self.kind!r}; known: {', '.join(FEATURE_KINDS)}")
        if len(self.rois) != k.arity or (k.arity == 2 and self.rois[0] == self.rois[1]):
            raise ValueError(f"feature {self.kind} needs {k.arity} distinct RoI(s), got {self.rois}")

    @property
    def spec(self) -> FeatureKind:
        return FEATURE_KINDS[self.kind]

    @property
    def key(self) -> str:
        """A short stable name, e.g. ``distance(gripper,handle)``."""
        return f"{self.kind}({','.join(self.rois)})"

    @property
    def relative(self) -> bool:
        return self.spec.relative

    def text(self, frame: str = "o_t") -> str:
        """Program expression of the feature at ``o_t`` (or at ``o_0`` for single-frame kinds)."""
        if frame == "o_0" and self.relative:
            return "0.0"
        return self.spec.text(frame, self.rois)

    def value(self, o_t: MotionFlow, o_0: MotionFlow) -> float:
        """The feature's value computed directly (for data analysis; programs run in the sandbox)."""
        return float(self.spec.value(o_t, o_0, self.rois))


def enumerate_features(rois: Sequence[str], kinds: Sequence[str] | None = None) -> list[Feature]:
    """Every feature of the grammar over ``rois`` (pairs in both orders only for asymmetric kinds)."""
    out = []
    for name in kinds or FEATURE_KINDS:
        kind = FEATURE_KINDS[name]
        if kind.arity == 1:
            out.extend(Feature(name, (r,)) for r in rois)
            continue
        for i, a in enumerate(rois):
            for j, b in enumerate(rois):
                if i == j or (kind.symmetric and j < i):
                    continue
                out.append(Feature(name, (a, b)))
    return out


@dataclass(frozen=True)
class TermPart:
    """``progress(feature, start, goal)``: start is the first-frame value (``initial``) or a parameter."""

    feature: Feature
    anchor: str = "initial"

    def __post_init__(self) -> None:
        if self.anchor not in ("initial", "fixed"):
            raise ValueError(f"anchor must be 'initial' or 'fixed', got {self.anchor!r}")


@dataclass(frozen=True)
class Term:
    """Within-stage progress: the mean of one or two :class:`TermPart` s, in [0, 1]."""

    parts: tuple[TermPart, ...]

    def __post_init__(self) -> None:
        if not 1 <= len(self.parts) <= 2:
            raise ValueError("a term has one or two parts")


CONDITION_KINDS = ("threshold", "done", "started")


@dataclass(frozen=True)
class Condition:
    """One test of a stage gate.

    ``threshold``: ``feature(o_t) [- feature(o_0)] op θ``. The two normalised kinds compare a
    progress term, in [0, 1], with θ — so they do not depend on where things started or on the
    objects' size: ``done`` — the previous stage's progress (first part of its term) is above θ;
    ``started`` — this stage's own progress is above θ (its quantity has begun to change).
    """

    feature: Feature | None = None
    op: str = ">"
    relative: bool = False
    kind: str = "threshold"

    def __post_init__(self) -> None:
        if self.kind not in CONDITION_KINDS:
            raise ValueError(f"condition kind must be one of {CONDITION_KINDS}, got {self.kind!r}")
        if self.op not in (">", "<"):
            raise ValueError(f"op must be '>' or '<', got {self.op!r}")
        if self.kind == "threshold":
            if self.feature is None:
                raise ValueError("a threshold condition needs a feature")
            if self.relative and self.feature.relative:
                object.__setattr__(self, "relative", False)  # already relative to o_0: the same condition
        else:
            object.__setattr__(self, "feature", None)
            object.__setattr__(self, "op", ">")
            object.__setattr__(self, "relative", False)

    def describe(self, stage: int) -> str:
        if self.kind == "done":
            return f"progress{stage - 1}>θ"
        if self.kind == "started":
            return f"progress{stage}>θ"
        assert self.feature is not None
        return f"{'Δ' if self.relative else ''}{self.feature.key}{self.op}θ"


@dataclass(frozen=True)
class Gate:
    """Stage entry: all of one or two conditions hold."""

    conditions: tuple[Condition, ...]

    def __post_init__(self) -> None:
        if not 1 <= len(self.conditions) <= 2:
            raise ValueError("a gate has one or two conditions")


@dataclass(frozen=True)
class StageBlock:
    """One subtask: its progress term and (after the first) its entry gate."""

    name: str
    term: Term
    gate: Gate | None = None


@dataclass(frozen=True)
class ParameterBounds:
    """Bounds and warm start of one parameter (from the data)."""

    low: float
    high: float
    default: float

    def clamp(self) -> ParameterBounds:
        """Ordered bounds at least 2e-3 wide (BO needs a box), the default moved inside them."""
        low, high = min(self.low, self.high), max(self.low, self.high)
        if high - low < 1e-6:
            low, high = low - 1e-3, high + 1e-3
        return ParameterBounds(low, high, float(np.clip(self.default, low, high)))


@dataclass(frozen=True)
class Genome:
    """A candidate's structure: stage blocks in subtask order plus how they combine."""

    blocks: tuple[StageBlock, ...]
    composition: str = "latest"
    blend: str = "staged"
    label: str = ""
    """Free text naming where the genome came from (initial, mutation of ..., recombination)."""
    bounds: Mapping[str, ParameterBounds] = field(default_factory=dict, compare=False, hash=False)
    """Parameter name → bounds/default; filled by the proposer from the data before rendering."""

    def __post_init__(self) -> None:
        if not self.blocks:
            raise ValueError("a genome needs at least one stage block")
        if self.blocks[0].gate is not None:
            raise ValueError("the first stage has no entry gate")
        if any(b.gate is None for b in self.blocks[1:]):
            raise ValueError("every stage after the first needs an entry gate")
        if self.composition not in COMPOSITIONS:
            raise ValueError(f"composition must be one of {COMPOSITIONS}")
        if self.blend not in BLENDS:
            raise ValueError(f"blend must be one of {BLENDS}")

    @property
    def num_stages(self) -> int:
        return len(self.blocks)

    def with_block(self, index: int, block: StageBlock, label: str = "") -> Genome:
        blocks = list(self.blocks)
        blocks[index] = block
        return replace(self, blocks=tuple(blocks), label=label or self.label)

    def features(self) -> list[Feature]:
        out: list[Feature] = []
        for b in self.blocks:
            out.extend(p.feature for p in b.term.parts)
            if b.gate is not None:
                out.extend(c.feature for c in b.gate.conditions if c.feature is not None)
        return out

    def parameter_names(self) -> list[str]:
        """Names of the parameters the rendered program declares, in declaration order."""
        names = []
        for k, b in enumerate(self.blocks):
            if b.gate is not None:
                names.extend(_gate_param(k, j) for j in range(len(b.gate.conditions)))
        for k, b in enumerate(self.blocks):
            for j, part in enumerate(b.term.parts):
                if part.anchor == "fixed":
                    names.append(_start_param(k, j))
                names.append(_goal_param(k, j))
        return names

    def signature(self) -> str:
        """A one-line description of the structure (for logs and the reflection text)."""
        parts = []
        for k, b in enumerate(self.blocks):
            gate = ""
            if b.gate is not None:
                gate = " & ".join(c.describe(k) for c in b.gate.conditions)
                gate = f" if {gate}"
            term = " + ".join(f"{p.feature.key}{'' if p.anchor == 'initial' else '*'}" for p in b.term.parts)
            parts.append(f"[{k}:{b.name}{gate} → {term}]")
        return f"{self.composition}/{self.blend} " + " ".join(parts)


def _gate_param(stage: int, j: int) -> str:
    return f"gate{stage}" + ("" if j == 0 else f"_{j}")


def _start_param(stage: int, j: int) -> str:
    return f"start{stage}" + ("" if j == 0 else f"_{j}")


def _goal_param(stage: int, j: int) -> str:
    return f"goal{stage}" + ("" if j == 0 else f"_{j}")


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _progress_expr(k: int, j: int, part: TermPart) -> str:
    f = part.feature
    start = f.text("o_0") if part.anchor == "initial" else f"theta[{_start_param(k, j)!r}]"
    return f"progress({f.text('o_t')}, {start}, theta[{_goal_param(k, j)!r}])"


def _condition_text(genome: Genome, k: int, c: Condition, param: str) -> str:
    if c.kind in ("done", "started"):
        src = k - 1 if c.kind == "done" else k
        return f"{_progress_expr(src, 0, genome.blocks[src].term.parts[0])} > theta[{param!r}]"
    assert c.feature is not None
    lhs = c.feature.text("o_t")
    if c.relative:
        lhs = f"{lhs} - {c.feature.text('o_0')}"
    return f"{lhs} {c.op} theta[{param!r}]"


def _term_lines(k: int, term: Term, indent: str, target: str) -> list[str]:
    exprs = [_progress_expr(k, j, part) for j, part in enumerate(term.parts)]
    if len(exprs) == 1:
        return [f"{indent}{target} = {exprs[0]}"]
    return [f"{indent}{target} = 0.5 * ({exprs[0]}", f"{indent}    + {exprs[1]})"]


def _describe_part(part: TermPart) -> str:
    start = "its first-frame value" if part.anchor == "initial" else "a tuned start"
    return f"{part.feature.key} from {start} to a tuned goal"


def render(genome: Genome, task: str, name: str) -> PotentialProgram:
    """The genome as program text plus its declared parameters (bounds from ``genome.bounds``)."""
    k_total = genome.num_stages
    lines = [
        "def potential(o_t, o_0, theta):",
        f'    """{task}: {genome.blend} potential over {k_total} subtasks ({genome.composition} gates);',
        '    written by the FLORA symbolic proposer."""',
        "    stage = 0",
    ]
    for k, b in enumerate(genome.blocks[1:], start=1):
        assert b.gate is not None
        conds = [_condition_text(genome, k, c, _gate_param(k, j)) for j, c in enumerate(b.gate.conditions)]
        test = " and ".join(conds)
        if genome.composition == "cascade":
            test = f"stage == {k - 1} and " + test
        lines.append(f"    # enter stage {k} ({b.name})")
        lines.append(f"    if {test}:")
        lines.append(f"        stage = {k}")
    if genome.blend == "staged":
        for k, b in enumerate(genome.blocks):
            indent = "        " if k_total > 1 else "    "
            if k_total > 1:
                lines.append("    else:" if k == k_total - 1 else f"    {'if' if k == 0 else 'elif'} stage == {k}:")
            lines.append(f"{indent}# {b.name}: " + "; ".join(_describe_part(p) for p in b.term.parts))
            lines.extend(_term_lines(k, b.term, indent, "within"))
        lines.append(f"    return stage_progress(stage, {k_total}, within), stage")
    else:
        for k, b in enumerate(genome.blocks):
            lines.append(f"    # {b.name}: " + "; ".join(_describe_part(p) for p in b.term.parts))
            lines.extend(_term_lines(k, b.term, "    ", f"term{k}"))
        total = " + ".join(f"term{k}" for k in range(k_total))
        lines.append(f"    return ({total}) / {k_total}, stage")
    source = "\n".join(lines) + "\n"
    params = []
    for pname in genome.parameter_names():
        b = genome.bounds.get(pname)
        if b is None:
            raise ValueError(f"genome has no bounds for parameter {pname!r}")
        b = b.clamp()
        params.append(ParameterSpec(pname, b.low, b.high, b.default, description=_param_description(genome, pname)))
    return PotentialProgram(name=name, source=source, parameters=tuple(params), description=genome.signature())


def _param_description(genome: Genome, pname: str) -> str:
    for k, b in enumerate(genome.blocks):
        if b.gate is not None:
            for j, c in enumerate(b.gate.conditions):
                if pname == _gate_param(k, j):
                    if c.feature is None:
                        which = f"stage {k - 1}'s" if c.kind == "done" else "this stage's own"
                        return f"threshold (0..1) on {which} progress to enter stage {k} {b.name}"
                    delta = " minus its first-frame value" if c.relative else ""
                    return f"threshold ({c.feature.spec.unit}) on {c.feature.key}{delta} to enter stage {k} {b.name}"
        for j, part in enumerate(b.term.parts):
            if pname == _goal_param(k, j):
                return f"value ({part.feature.spec.unit}) of {part.feature.key} at the end of stage {k} {b.name}"
            if pname == _start_param(k, j):
                return f"value ({part.feature.spec.unit}) of {part.feature.key} at the start of stage {k} {b.name}"
    return ""


def gate_param(stage: int, j: int = 0) -> str:
    """Parameter name of condition ``j`` of stage ``stage``'s gate (as :func:`render` declares it)."""
    return _gate_param(stage, j)


def goal_param(stage: int, j: int = 0) -> str:
    return _goal_param(stage, j)


def start_param(stage: int, j: int = 0) -> str:
    return _start_param(stage, j)
