"""The grammar and the symbolic proposer on a task spec it has never seen (made up here)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from flora.learning.grammar import (
    Condition,
    Feature,
    Gate,
    Genome,
    ParameterBounds,
    StageBlock,
    Term,
    TermPart,
    enumerate_features,
    render,
)
from flora.learning.labels import oracle_labels
from flora.learning.proposer import ProposalContext, ScoredCandidate
from flora.learning.symbolic import SymbolicProposer
from flora.learning.task_spec import TaskSpec
from flora.potential import compile_program, describe_language, describe_primitives, literal_roi_names
from tests.unit.learning import synthetic


def _context(spec: TaskSpec, reflection=(), seen=frozenset(), iteration: int = 0) -> ProposalContext:
    return ProposalContext(spec=spec, language=describe_language(), primitives=describe_primitives(),
                           iteration=iteration, reflection=list(reflection), seen_sources=seen)


def _proposer(n: int = 3) -> tuple[SymbolicProposer, list]:
    spec = synthetic.spec()
    demos = [synthetic.demo(s) for s in range(n)]
    return SymbolicProposer(spec, demos, oracle_labels(demos, spec)), demos


def test_features_cover_every_roi_and_kind() -> None:
    feats = enumerate_features(("a", "b", "c"))
    keys = {f.key for f in feats}
    assert "distance(a,b)" in keys and "distance(b,a)" not in keys  # symmetric: one order
    assert "vertical_offset(a,b)" in keys and "vertical_offset(b,a)" not in keys  # antisymmetric
    assert "twist_z(c)" in keys and "height_change(a)" in keys
    with pytest.raises(ValueError):
        Feature("distance", ("a", "a"))
    with pytest.raises(ValueError):
        Feature("teleport", ("a",))


@pytest.mark.parametrize("stages", [1, 2, 4])
@pytest.mark.parametrize(("composition", "blend"), [("latest", "staged"), ("cascade", "staged"),
                                                    ("latest", "additive")])
def test_rendered_genomes_compile_and_run(stages: int, composition: str, blend: str) -> None:
    d = Feature("distance", ("hand", "block"))
    h = Feature("height_change", ("block",))
    blocks = [StageBlock("s0", Term((TermPart(d, "initial"),)))]
    gates = [Gate((Condition(h, ">"), Condition(d, "<", relative=True))), Gate((Condition(kind="done"),)),
             Gate((Condition(kind="started"), Condition(h, "<")))]
    for k in range(1, stages):
        blocks.append(StageBlock(f"s{k}", Term((TermPart(h, "fixed"), TermPart(d))), gates[(k - 1) % 3]))
    genome = Genome(tuple(blocks), composition, blend)
    bounds = {n: ParameterBounds(-1.0, 1.0, 0.01) for n in genome.parameter_names()}
    program = render(replace(genome, bounds=bounds), "made_up", "p")
    compiled = compile_program(program)
    p, s = compiled.evaluate_trajectory(synthetic.episode(0)[0], program.defaults())
    assert np.all((p >= 0) & (p <= 1)) and np.all((s >= 0) & (s < stages))
    assert literal_roi_names(program.source) <= {"hand", "block"}


def test_initial_proposals_are_valid_diverse_and_use_only_the_spec_rois() -> None:
    proposer, demos = _proposer()
    programs, stats = proposer.propose(_context(proposer.spec), 6, np.random.default_rng(0))
    assert stats.returned == 6 and stats.invalid == 0
    assert len({p.source for p in programs}) == 6
    for program in programs:
        assert literal_roi_names(program.source) <= set(synthetic.ROIS)
        compiled = compile_program(program)  # the sandbox's checks, as for an LLM reply
        p, s = compiled.evaluate_trajectory(demos[0].flows, program.defaults())
        assert p.shape == (demos[0].length,) and s.max() <= 2
        for spec in program.parameters:
            assert spec.low <= spec.default <= spec.high
    # Data-driven: the best program's first stage follows the hand approaching the block or moving.
    first = proposer.genome_of(programs[0])
    assert first is not None and "hand" in first.blocks[0].term.parts[0].feature.rois


def test_mutation_and_recombination_of_the_reflection_set_give_new_valid_programs() -> None:
    proposer, demos = _proposer()
    rng = np.random.default_rng(1)
    first, _ = proposer.propose(_context(proposer.spec), 4, rng)
    reflection = [ScoredCandidate(program=p, theta=p.defaults(), train_score=2.0 - 0.1 * i, val_score=2.0 - 0.1 * i,
                                  terms={"stage_acc/1": 0.3, "within_prog/1": 0.2}) for i, p in enumerate(first)]
    seen = frozenset(p.source for p in first)
    later, stats = proposer.propose(_context(proposer.spec, reflection, seen, 1), 8, rng)
    assert stats.returned == 8
    assert not {p.source for p in later} & seen  # never proposes what was evaluated
    labels = {proposer.genome_of(p).label for p in later}
    assert any(lab.startswith("mutated") for lab in labels)
    assert "recombined two parents" in labels or any("changed" in lab for lab in labels)
    parents = [proposer.genome_of(p) for p in first]
    for program in later:
        compile_program(program).evaluate_trajectory(demos[1].flows, program.defaults())
        child = proposer.genome_of(program)
        # Every child shares stage blocks with some parent: it is an edit, not a fresh draw.
        assert any(sum(a == b for a, b in zip(child.blocks, par.blocks, strict=True)) >= 1 for par in parents)


def test_reflection_weakness_steers_which_stage_is_mutated() -> None:
    proposer, _ = _proposer()
    rng = np.random.default_rng(2)
    (program,), _ = proposer.propose(_context(proposer.spec), 1, rng)
    parent = proposer.genome_of(program)
    weak_stage1 = ScoredCandidate(program=program, theta={}, train_score=1.0, val_score=1.0,
                                  terms={"stage_acc/0": 1.0, "within_prog/0": 1.0, "stage_acc/1": 0.0,
                                         "within_prog/1": -1.0, "stage_acc/2": 1.0, "within_prog/2": 1.0})
    changed = []
    for _ in range(40):
        child = proposer._mutate(parent, weak_stage1, rng)
        changed.extend(k for k in range(3) if child.blocks[k] != parent.blocks[k])
    counts = np.bincount(changed, minlength=3)
    assert counts[1] > counts[0] + counts[2]


def test_a_stage_that_only_holds_counts_its_progress_from_the_first_frame() -> None:
    # The synthetic task's last stage ("in_bin") is each demo's final frame: no feature moves in it,
    # so its data-driven start equals its goal and a fixed start would make its progress a step.
    proposer, _ = _proposer()
    last = proposer.spec.num_stages - 1
    moving = [f for f in proposer.table.features if proposer._moves_in_stage(1, f)]
    assert moving and not any(proposer._moves_in_stage(last, f) for f in proposer.table.features)
    rng = np.random.default_rng(3)
    programs, _ = proposer.propose(_context(proposer.spec), 6, rng)
    genomes = [proposer.genome_of(p) for p in programs]
    assert all(part.anchor == "initial" for g in genomes for part in g.blocks[last].term.parts)
    # Held for a while (a lid left open), every feature jitters in it and some rank above others; its
    # progress is still the motion that brought it about — the previous stage's — from the first frame.
    spec = synthetic.spec()
    demos = [synthetic.demo(s, hold=8) for s in range(3)]
    held = SymbolicProposer(spec, demos, oracle_labels(demos, spec))
    top = held.term_ranking[last][: held.config.alternatives]
    assert top and not any(held._moves_in_stage(last, c.feature) for c in top)
    carried = {c.feature for c in held.term_ranking[last - 1]}
    programs, _ = held.propose(_context(spec), 6, np.random.default_rng(5))
    for program in programs:
        part = held.genome_of(program).blocks[last].term.parts[0]
        assert part.feature in carried and part.anchor == "initial"
    term = held.genome_of(programs[0]).blocks[last].term
    for _ in range(60):  # and mutation draws from the same features (J cannot tell still ones apart)
        term = held._mutate_term(last, term, rng)
        assert all(p.feature in carried and p.anchor == "initial" for p in term.parts)
    for _ in range(60):  # nor does mutation make it a step
        term = proposer._mutate_term(last, genomes[0].blocks[last].term, rng)
        assert all(part.anchor == "initial" for part in term.parts)
    # Where the feature does move, the stage may still start from where the previous one ended.
    carry = [f for f in moving if proposer._anchor_for(1, f) == "fixed"]
    assert carry, "the carry stage starts where the reach ended for some feature"


def test_an_absolute_gate_evaluated_at_the_first_frame_is_shut_there_by_twice_the_noise() -> None:
    proposer, _ = _proposer()
    (program,), _ = proposer.propose(_context(proposer.spec), 1, np.random.default_rng(4))
    base = proposer.genome_of(program)
    absolute = [f for f in proposer.table.features if not f.relative and f.spec.unit == "m"]
    floor = 2 * 0.005
    for f in absolute:
        start = np.array([c[0] for c in proposer.table.column(f)])
        for op in ("<", ">"):
            gate = Gate((Condition(f, op, False),))
            for composition in ("latest", "cascade"):
                genome = replace(base, composition=composition)
                genome = genome.with_block(1, replace(genome.blocks[1], gate=gate))
                genome = genome.with_block(2, replace(genome.blocks[2], gate=gate))
                bounds = proposer._bounds(genome)
                for k in (1, 2):
                    b = bounds[f"gate{k}"]
                    if composition == "cascade" and k == 2:
                        continue  # evaluated only once stage 1 is reached, never at the first frame
                    if op == "<":
                        assert b.high <= start.min() - floor + 1e-3
                    else:
                        assert b.low >= start.max() + floor - 1e-3
                    assert b.low <= b.default <= b.high
    # A cascade's later gate keeps the data's range: it may well hold at t = 0 (a gripper opening
    # again to release) without deciding anything there.
    f = absolute[0]
    cond = Condition(f, "<", False)
    genome = replace(base, composition="cascade").with_block(2, replace(base.blocks[2], gate=Gate((cond,))))
    assert proposer._bounds(genome)["gate2"].high >= np.concatenate(proposer.table.column(f)).max()


def test_a_gate_on_a_change_keeps_clear_of_jitter_on_the_side_it_is_read() -> None:
    proposer, _ = _proposer()
    (program,), _ = proposer.propose(_context(proposer.spec), 1, np.random.default_rng(4))
    base = proposer.genome_of(program)
    floor = 2 * 0.005
    features = [f for f in proposer.table.features if not f.relative and f.spec.unit == "m"]
    sides = set()
    for f in features:
        for op in ("<", ">"):
            cond = Condition(f, op, True)
            _, thr, _ = proposer._condition_stats(2, cond)
            for composition in ("latest", "cascade"):
                genome = replace(base, composition=composition)
                genome = genome.with_block(1, replace(genome.blocks[1], gate=Gate((cond,))))
                genome = genome.with_block(2, replace(genome.blocks[2], gate=Gate((cond,))))
                bounds = proposer._bounds(genome)
                for k in (1, 2):
                    b = bounds[f"gate{k}"]
                    assert b.low <= b.default <= b.high
                    if composition == "cascade" and k == 2:
                        # Read only once stage 1 holds: the side of no change the data chose.
                        above = thr >= 0
                        sides.add((op, above))
                    else:  # read at t = 0, where the change is 0: its own direction
                        above = op == ">"
                    # (where the data never pass the floor, the box ends at it)
                    if above:
                        assert b.low >= floor - 1e-9 or np.isclose(b.high, floor), (f, op, k, b)
                    else:
                        assert b.high <= -floor + 1e-9 or np.isclose(b.low, -floor), (f, op, k, b)
    # Either side is reachable for either op (the peg lowered into its hole: "< +3 cm").
    assert ("<", True) in sides and (">", True) in sides and ("<", False) in sides


def test_a_gate_its_bounds_keep_shut_on_every_demo_is_replaced_by_one_that_opens() -> None:
    # Meta-World button-press-topdown (session 19): a "latest" gate on a change that the data
    # separate on the side that holds at t = 0 is pushed past the noise band to where no demo
    # frame passes; it never opened on a demo and opened on random trajectories.
    proposer, _ = _proposer()
    (program,), _ = proposer.propose(_context(proposer.spec), 1, np.random.default_rng(4))
    base = replace(proposer.genome_of(program), composition="latest")
    stage = 2
    frames = proposer.table.segments(stage)
    dead, alive = [], []
    for f in proposer.table.features:
        if f.relative or f.spec.unit != "m":
            continue
        for op in ("<", ">"):
            cond = Condition(f, op, True)
            genome = base.with_block(stage, replace(base.blocks[stage], gate=Gate((cond,))))
            bound = proposer._bounds(genome)[f"gate{stage}"]
            values = np.concatenate([proposer.table.column(f, relative=True)[d][a:e] for d, a, e in frames])
            opens = np.any(values < bound.high) if op == "<" else np.any(values > bound.low)
            assert proposer._opens_on_demos(genome, stage, (cond,)) == bool(opens)
            (dead if not opens else alive).append(genome)
    assert dead and alive
    for genome in dead:
        repaired = proposer.genome_of(proposer._finish(genome))
        gate = repaired.blocks[stage].gate
        assert gate is not None and gate != genome.blocks[stage].gate
        assert proposer._opens_on_demos(repaired, stage, gate.conditions)
        others = [k for k in range(genome.num_stages) if k != stage]
        assert [repaired.blocks[k] for k in others] == [genome.blocks[k] for k in others]
    for genome in alive:  # a gate that can open is left as it is
        assert proposer.genome_of(proposer._finish(genome)).blocks[stage].gate == genome.blocks[stage].gate


def test_a_gate_whose_two_conditions_never_hold_together_keeps_the_one_that_opens() -> None:
    # Meta-World lever-pull (session 19): "the lever's progress > θ and Δheight > θ'" with the
    # progress measured downwards: the two never held on one frame, and no demo reached the stage.
    proposer, _ = _proposer()
    (program,), _ = proposer.propose(_context(proposer.spec), 1, np.random.default_rng(4))
    base = replace(proposer.genome_of(program), composition="cascade")
    stage = 1  # many frames: each condition alone opens on some
    conds = [Condition(f, op, True) for f in proposer.table.features if not f.relative and f.spec.unit == "m"
             for op in ("<", ">")]
    found = 0
    for i, a in enumerate(conds):
        for b in conds[i + 1:]:
            genome = base.with_block(stage, replace(base.blocks[stage], gate=Gate((a, b))))
            alone = [c for c in (a, b) if proposer._opens_on_demos(genome, stage, (c,))]
            if len(alone) < 2 or proposer._opens_on_demos(genome, stage, (a, b)):
                continue
            found += 1
            gate = proposer.genome_of(proposer._finish(genome)).blocks[stage].gate
            assert gate is not None and len(gate.conditions) == 1 and gate.conditions[0] in alone
    assert found
