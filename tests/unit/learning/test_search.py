"""Algorithm 1 on synthetic demos: BO improves θ, the outer loop keeps the best, the reflection set is used."""

from __future__ import annotations

import numpy as np
import pytest

from flora.learning.dataset import split
from flora.learning.labels import oracle_labels
from flora.learning.proposer import ProposalContext, ProposalStats
from flora.learning.search import (
    LabelledDemo,
    SearchConfig,
    SearchError,
    _inner_loop,
    evaluate,
    finished_share,
    late_start_demos,
    mean_setback,
    reach_gain,
    run_search,
    scaled_demos,
    setback,
    stage_diagnostics,
)
from flora.learning.surrogate import SurrogateWeights
from flora.learning.symbolic import SymbolicProposer
from flora.potential import ParameterSpec, PotentialProgram, compile_program
from tests.unit.learning import synthetic


class RecordingProposer:
    """Wraps a proposer and keeps every context it was given."""

    name = "recording"

    def __init__(self, inner) -> None:
        self.inner = inner
        self.contexts: list[ProposalContext] = []

    def propose(self, context, k, rng):
        self.contexts.append(context)
        return self.inner.propose(context, k, rng)


# Two first stages of the synthetic task: one scored on the hand's height above the block alone (a
# gripper descending beside the block completes it), one on the hand's distance to the block.
HEIGHT_ONLY = PotentialProgram("height_only", (
    "def potential(o_t, o_0, theta):\n"
    "    z, z0 = axis_offset(o_t, 'hand', 'block', 'z'), axis_offset(o_0, 'hand', 'block', 'z')\n"
    "    return progress(z, z0, 0.02), 0\n"))
DISTANCE = PotentialProgram("distance", (
    "def potential(o_t, o_0, theta):\n"
    "    return progress(distance(o_t, 'hand', 'block'), distance(o_0, 'hand', 'block'), 0.02), 0\n"))


@pytest.fixture(scope="module")
def splits() -> tuple[list[LabelledDemo], list[LabelledDemo]]:
    spec = synthetic.spec()
    demos = [synthetic.demo(s) for s in range(5)]
    labels = {d.name: lab for d, lab in zip(demos, oracle_labels(demos, spec), strict=True)}
    train, val = split(demos, seed=0)
    return ([LabelledDemo(d, labels[d.name]) for d in train], [LabelledDemo(d, labels[d.name]) for d in val])


def test_search_tunes_theta_keeps_the_best_and_reflects(splits) -> None:
    train, val = splits
    spec = synthetic.spec()
    proposer = RecordingProposer(SymbolicProposer(spec, [d.demo for d in train], [d.labels for d in train]))
    # A budget of the warm start plus two Sobol points (no GP fit): the outer loop is what is tested here.
    config = SearchConfig(iterations=2, candidates=3, top_m=2, bo_budget=3, bo_initial_points=3, seed=1)
    result = run_search(proposer, spec, train, val, config, progress=False)
    assert len(result.history) == 6
    # Algorithm 1 keeps the best so far: non-decreasing, and the returned best is the maximum of all v_k.
    assert all(b >= a for a, b in zip(result.best_per_iteration, result.best_per_iteration[1:], strict=False))
    assert result.best.value == max(r.value for r in result.history)
    assert result.best.value > 2.0  # of at most 3 (C_stage + C_prog + C_pbrs per demo)
    # The warm start is evaluated first, so θ* is never worse than a θ_0 that finishes no more demos (finish rule).
    for r in result.history:
        start, _ = evaluate(compile_program(r.program), r.program.defaults(), train, config.gamma, SurrogateWeights())
        assert r.train.total >= start.total - 1e-9
    # From the second iteration the proposer is given the top-m so far, best first, with per-stage scores.
    first, second = proposer.contexts[0], proposer.contexts[1]
    assert first.reflection == [] and len(second.reflection) == 2
    assert second.reflection[0].terms["selection"] >= second.reflection[1].terms["selection"]
    assert "J_scaled" in second.reflection[0].terms  # the invariance check on scaled demos
    assert {"stage_acc/1", "within_prog/1", "c_prog"} <= set(second.reflection[0].terms)
    assert "demo 0: p at" in second.reflection[0].curve_summary
    assert len(second.seen_sources) == 3


def test_the_inner_loop_improves_a_poor_warm_start(splits) -> None:
    train, val = splits
    source = (
        "def potential(o_t, o_0, theta):\n"
        "    stage = 0\n"
        "    if distance(o_t, 'hand', 'block') < theta['near']:\n"
        "        stage = 1\n"
        "    return stage_progress(stage, 3, progress(distance(o_t, 'block', 'bin'), distance(o_0, 'block', 'bin'),"
        " theta['goal'])), stage\n"
    )
    params = (ParameterSpec("near", 0.0, 0.3, 0.29), ParameterSpec("goal", 0.0, 0.4, 0.35))
    program = PotentialProgram("poor", source, params)
    record = _inner_loop(program, 0, train, val, SearchConfig(bo_budget=10, bo_initial_points=4, seed=0), 3, seed=0)
    start, _ = evaluate(compile_program(program), program.defaults(), train, 0.99, SurrogateWeights())
    assert record.train.total > start.total + 0.1  # BO found a clearly better θ than the warm start
    assert record.theta != program.defaults() and record.bo_evaluations == 10


def test_stage_diagnostics_read_per_stage_accuracy_and_monotonicity() -> None:
    labels = [np.array([0, 0, 0, 1, 1, 1, 2])]
    curves = [(np.array([0.0, 0.1, 0.2, 0.5, 0.4, 0.3, 1.0]), np.array([0, 0, 1, 1, 1, 1, 2]))]
    d = stage_diagnostics(curves, labels, 3)
    assert d["stage_acc/0"] == pytest.approx(2 / 3) and d["stage_acc/1"] == 1.0 and d["stage_acc/2"] == 1.0
    assert d["within_prog/0"] == pytest.approx(1.0) and d["within_prog/1"] == pytest.approx(-1.0)


class BrokenProposer:
    name = "broken"

    def propose(self, context, k, rng):
        bad = PotentialProgram("nan", "def potential(o_t, o_0, theta):\n    return np.nan, 0\n")
        return [bad], ProposalStats(requested=k, returned=1)


def test_a_search_where_every_program_fails_says_so(splits) -> None:
    train, val = splits
    with pytest.raises(SearchError, match="no candidate could be scored"):
        run_search(BrokenProposer(), synthetic.spec(), train, val,
                   SearchConfig(iterations=1, candidates=1, bo_budget=2, bo_initial_points=1), progress=False)


def test_invariance_copies_scale_the_scene_and_start_late(splits) -> None:
    train, _ = splits
    big = scaled_demos(train, 1.15)
    np.testing.assert_allclose(big[0].demo.flows[3].points, 1.15 * train[0].demo.flows[3].points)
    np.testing.assert_array_equal(big[0].labels, train[0].labels)
    late = late_start_demos(train, 0.5)
    for d, cut in zip(train, late, strict=True):
        first = int(np.flatnonzero(d.labels != 0)[0])
        assert cut.demo.length == d.demo.length - first // 2
        assert cut.demo.flows[0] is d.demo.flows[first // 2]
        np.testing.assert_array_equal(cut.labels, d.labels[first // 2:])


def test_the_reach_check_catches_a_reach_that_only_measures_height(splits) -> None:
    train, val = splits
    demos = [*train, *val]
    gains = {p.name: reach_gain(compile_program(p), {}, demos, 0.10, "hand") for p in (HEIGHT_ONLY, DISTANCE)}
    assert gains["height_only"] > 0.95  # descending beside the block earns the whole reach
    assert gains["distance"] < 0.75  # ending 10 cm beside a block it came 27 cm to: ~2/3 of the gain
    assert reach_gain(compile_program(DISTANCE), {}, demos, 0.10, "gripper") is None  # no such RoI: no check


def test_setback_is_a_fall_that_lasts_not_a_glitch() -> None:
    rising = np.linspace(0.0, 1.0, 20)
    assert setback(rising) == 0.0
    glitch = rising.copy()
    glitch[8] = 0.0  # one frame lost: the running median ignores it
    assert setback(glitch) == 0.0
    fallen = np.array([0.0, 0.2, 0.33, 0.33, 0.25, 0.25, 0.25, 0.25, 0.4, 0.6])  # held 0.33, fell to 0.25
    assert setback(fallen) == pytest.approx(0.08)
    assert setback(fallen, window=1) == pytest.approx(0.08)
    assert setback(glitch, window=1) == pytest.approx(rising[7])  # unsmoothed, the glitch counts
    assert mean_setback([(rising, rising), (fallen, fallen)], 3) == pytest.approx(0.04)
    assert setback(np.array([])) == 0.0


def test_the_setback_check_lowers_the_selection_value(splits) -> None:
    train, val = splits
    # Progress towards the bin that starts over from 0 when the hand leaves the block: a demo's potential falls.
    source = (
        "def potential(o_t, o_0, theta):\n"
        "    near = distance(o_t, 'hand', 'block') < theta['near']\n"
        "    p = progress(distance(o_t, 'block', 'bin'), distance(o_0, 'block', 'bin'), 0.02)\n"
        "    return (p if near else 0.0), 0\n"
    )
    program = PotentialProgram("falls", source, (ParameterSpec("near", 0.0, 0.3, 0.05),))
    plain = _inner_loop(program, 0, train, val, SearchConfig(bo_budget=4, setback_weight=0.0), 1, seed=0)
    weighted = _inner_loop(program, 0, train, val, SearchConfig(bo_budget=4, setback_weight=5.0), 1, seed=0)
    assert plain.setback is not None and weighted.setback is not None
    assert weighted.value <= plain.value + 1e-9
    assert "setback" in weighted.scored().terms
    with pytest.raises(ValueError, match="setback_window"):
        SearchConfig(setback_window=2)


# The synthetic demos are labelled "in_bin" (stage 2) on their last frame alone, as a demo cut at its
# success is. Entering that stage here drops the potential to 0, so J alone prefers a gate that never opens.
FALLS_ON_FINISH = (
    "def potential(o_t, o_0, theta):\n"
    "    d = distance(o_t, 'block', 'bin')\n"
    "    if d < theta['done']:\n"
    "        return 0.0, 2\n"
    "    return 0.5 * progress(d, distance(o_0, 'block', 'bin'), 0.03), 1\n"
)


def test_the_finish_rule_keeps_each_demos_success_in_its_labelled_stage(splits) -> None:
    train, val = splits
    program = PotentialProgram("falls_on_finish", FALLS_ON_FINISH, (ParameterSpec("done", 0.0, 0.3, 0.005),))
    record = _inner_loop(program, 0, train, val, SearchConfig(bo_budget=8, bo_initial_points=4, seed=0), 3, seed=0)
    closed, curves = evaluate(compile_program(program), {"done": 0.005}, train, 0.99, SurrogateWeights())
    assert finished_share(curves, train) == 0.0
    assert record.finished == 1.0  # every demo ends in "in_bin" ...
    assert record.train.total < closed.total  # ... though J alone scores the gate that never opens higher
    assert record.scored().terms["demos_finished"] == 1.0


def test_the_finish_rule_falls_back_to_bos_best_when_no_theta_finishes(splits) -> None:
    train, val = splits
    program = PotentialProgram("never_finishes", FALLS_ON_FINISH, (ParameterSpec("done", 0.0, 0.01, 0.005),))
    record = _inner_loop(program, 0, train, val, SearchConfig(bo_budget=6, bo_initial_points=3, seed=0), 3, seed=0)
    start, _ = evaluate(compile_program(program), program.defaults(), train, 0.99, SurrogateWeights())
    assert record.finished == 0.0 and record.train.total >= start.total - 1e-9


def test_finished_share_reads_each_demos_last_frame() -> None:
    demos = [LabelledDemo(None, np.array([0, 1, 2])), LabelledDemo(None, np.array([0, 1, 1]))]  # type: ignore[arg-type]
    curves = [(np.zeros(3), np.array([0, 1, 2])), (np.zeros(3), np.array([0, 1, 2]))]
    assert finished_share(curves, demos) == 0.5
    assert finished_share([], []) == 1.0


class FixedProposer:
    """Proposes the same programs every iteration."""

    name = "fixed"

    def __init__(self, programs) -> None:
        self.programs = programs

    def propose(self, context, k, rng):
        return list(self.programs), ProposalStats(requested=k, returned=len(self.programs))


def test_the_selection_prefers_a_reach_within_the_gate_over_a_higher_value(splits) -> None:
    train, val = splits
    base = dict(iterations=1, candidates=2, bo_budget=1, bo_initial_points=1, reach_check_offset=0.20,
                reach_check_roi="hand", reach_check_weight=0.0, invariance_scales=(), invariance_late_start=0.0)
    ungated = run_search(FixedProposer([HEIGHT_ONLY, DISTANCE]), synthetic.spec(), train, val,
                         SearchConfig(**base, reach_check_max=1.0), progress=False)
    by_name = {r.program.name: r for r in ungated.history}
    assert by_name["height_only"].reach_gain > 0.95 and by_name["distance"].reach_gain < 0.5
    assert by_name["height_only"].value > by_name["distance"].value  # J alone prefers the gameable reach
    assert ungated.best.program.name == "height_only"
    gated = run_search(FixedProposer([HEIGHT_ONLY, DISTANCE]), synthetic.spec(), train, val,
                       SearchConfig(**base, reach_check_max=0.5), progress=False)
    assert gated.best.program.name == "distance"
    # With no candidate within the gate, the best value still wins: the search never comes back empty.
    alone = run_search(FixedProposer([HEIGHT_ONLY]), synthetic.spec(), train, val,
                       SearchConfig(**base, reach_check_max=0.5), progress=False)
    assert alone.best.program.name == "height_only"


def test_the_reflection_set_is_in_the_selections_order(splits) -> None:
    """The next round refines what the selection would choose: a reach within the gate comes first."""
    train, val = splits
    base = dict(iterations=2, candidates=2, bo_budget=1, bo_initial_points=1, top_m=1, reach_check_offset=0.20,
                reach_check_roi="hand", reach_check_weight=0.0, invariance_scales=(), invariance_late_start=0.0)
    for gate, first in ((1.0, "height_only"), (0.5, "distance")):
        proposer = RecordingProposer(FixedProposer([HEIGHT_ONLY, DISTANCE]))
        run_search(proposer, synthetic.spec(), train, val, SearchConfig(**base, reach_check_max=gate), progress=False)
        assert [c.program.name for c in proposer.contexts[1].reflection] == [first]
