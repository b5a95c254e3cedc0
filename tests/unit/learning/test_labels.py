"""Stage labels: the flow-event heuristic, the oracle, label files, accuracy against the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.flow import MotionFlow
from flora.learning.dataset import Demo
from flora.learning.labels import (
    HeuristicConfig,
    LabelError,
    file_labels,
    heuristic_labels,
    label_accuracy,
    make_labels,
    oracle_labels,
    rest_activity,
    segment_piecewise_linear,
)
from flora.learning.task_spec import TaskSpec
from tests.unit.learning import synthetic


def test_piecewise_linear_segmentation_finds_the_kinks() -> None:
    t = np.arange(30, dtype=float)
    y = np.where(t < 12, 0.0, t - 12) + np.where(t < 22, 0.0, -(t - 22) * 2)  # flat, rising, falling
    assert segment_piecewise_linear(y[:, None], 3) == [0, 12, 22]
    assert segment_piecewise_linear(y[:, None], 1) == [0]
    assert segment_piecewise_linear(np.zeros((2, 1)), 3) == [0, 1, 2]  # fewer frames than stages


def test_heuristic_labels_follow_the_flow_events() -> None:
    demos = [synthetic.demo(s) for s in range(4)]
    labels = heuristic_labels(demos, synthetic.spec())
    for d, lab in zip(demos, labels, strict=True):
        assert lab.shape == (d.length,)
        assert np.all(np.diff(lab) >= 0)  # stages in order
        assert lab[-1] == 2 and np.count_nonzero(lab == 2) == 1  # the success frame is the done stage
        # The reach/carry boundary is where the hand reaches the block and both start to move.
        boundary = int(np.flatnonzero(lab == 1)[0])
        true_boundary = int(np.flatnonzero(d.oracle_stages == 1)[0])
        assert abs(boundary - true_boundary) <= 2
    accuracy = label_accuracy(labels, demos)
    assert accuracy is not None and accuracy["overall"] > 0.9


def test_heuristic_without_a_done_stage_uses_every_stage_for_work() -> None:
    demos = [synthetic.demo(s) for s in range(2)]
    labels = heuristic_labels(demos, synthetic.spec(), HeuristicConfig(done_stage="no"))
    for lab in labels:
        assert set(lab.tolist()) == {0, 1, 2}
        assert np.count_nonzero(lab == 2) > 1


def test_oracle_labels_are_the_sim_truth_and_need_it() -> None:
    demos = [synthetic.demo(s) for s in range(2)]
    labels = oracle_labels(demos, synthetic.spec())
    for d, lab in zip(demos, labels, strict=True):
        np.testing.assert_array_equal(lab, d.oracle_stages)
    assert label_accuracy(labels, demos)["overall"] == 1.0
    from dataclasses import replace

    blind = replace(demos[0], oracle_stages=None)
    with pytest.raises(LabelError, match="no /sim/ground_truth/state"):
        oracle_labels([blind], synthetic.spec())
    assert label_accuracy(labels[:1], [blind]) is None


def test_label_files_yaml_lists_firsts_and_csv(tmp_path: Path) -> None:
    spec = synthetic.spec()
    a, b = synthetic.demo(0, steps=6), synthetic.demo(1, steps=5)
    path = tmp_path / "labels.yaml"
    path.write_text(f"{a.name}: [0, 0, reach_block, 1, carry_block, in_bin]\n"
                    f"{b.name}: {{reach_block: 0, carry_block: 2, in_bin: 4}}\n")
    la, lb = file_labels(path, [a, b], spec)
    assert la.tolist() == [0, 0, 0, 1, 1, 2]
    assert lb.tolist() == [0, 0, 1, 1, 2]
    csv = tmp_path / "labels.csv"
    csv.write_text("bag,step,stage\n" + "".join(f"{b.name},{t},{s}\n" for t, s in enumerate([0, 1, 1, 2, 2])))
    assert make_labels(str(csv), [b], spec)[0].tolist() == [0, 1, 1, 2, 2]


@pytest.mark.parametrize(("text", "match"), [
    ("{name}: [0, 0, 1]\n", "3 labels for 5 steps"),
    ("{name}: [0, 0, 1, 7, 2]\n", r"stage index 7 is outside 0\.\.2"),
    ("{name}: [0, 0, 1, fly, 2]\n", "unknown stage 'fly'"),
    ("{name}: {{carry_block: 3, in_bin: 1}}\n", "must not decrease"),
    ("other.mcap: [0, 0, 0, 0, 0]\n", "no labels for bag synthetic_seed1.mcap"),
    ("- just a list\n", "maps bag file names"),
])
def test_bad_label_files_say_what_is_wrong(tmp_path: Path, text: str, match: str) -> None:
    b = synthetic.demo(1, steps=5)
    path = tmp_path / "labels.yaml"
    path.write_text(text.format(name=b.name))
    with pytest.raises(LabelError, match=match):
        file_labels(path, [b], synthetic.spec())


def test_bad_csv_and_unknown_sources(tmp_path: Path) -> None:
    b = synthetic.demo(1, steps=3)
    csv = tmp_path / "labels.csv"
    csv.write_text("bag,step,stage\n" f"{b.name},0,0\n{b.name},2,1\n")
    with pytest.raises(LabelError, match=r"no label for step\(s\) \[1\]"):
        file_labels(csv, [b], synthetic.spec())
    csv.write_text("file,frame\nx,1\n")
    with pytest.raises(LabelError, match="header bag,step,stage"):
        file_labels(csv, [b], synthetic.spec())
    with pytest.raises(LabelError, match="not one of heuristic, oracle, vlm and no such file"):
        make_labels("gpt-labels.yaml", [b], synthetic.spec())


def _pick_and_place_demo(seed: int) -> tuple[Demo, TaskSpec]:
    """A demo whose carry stage holds two motion regimes (a fast lift, then a slow traverse) and whose
    subtasks start from rest: reach, pause (grasp), lift + traverse, pause (align), lower, success."""
    rng = np.random.default_rng(seed)
    reach, grasp, lift, traverse, settle, lower = (int(rng.integers(a, b)) for a, b in
                                                   ((10, 14), (3, 5), (4, 6), (12, 16), (3, 5), (8, 11)))
    hand0, block0, goal = np.array([0.0, 0.0, 0.3]), np.array([0.1, 0.0, 0.02]), np.array([0.4, 0.0, 0.02])
    path = [(hand0 + a * (block0 - hand0), block0, 0) for a in np.linspace(0, 1, reach, endpoint=False)]
    path += [(block0, block0, 0)] * (grasp // 2) + [(block0, block0, 1)] * (grasp - grasp // 2)
    lift_by = np.array([0.0, 0.0, 0.15])
    top = block0 + lift_by
    path += [(p, p, 1) for p in (block0 + a * (top - block0) for a in np.linspace(0, 1, lift, endpoint=False))]
    above = goal + lift_by
    path += [(p, p, 1) for p in (top + a * (above - top) for a in np.linspace(0, 1, traverse, endpoint=False))]
    path += [(above, above, 1)] * settle
    path += [(p, p, 2) for p in (above + a * (goal - above) for a in np.linspace(0, 1, lower + 1)[1:])]
    path += [(goal, goal, 3)]
    shapes = {r: 0.01 * rng.standard_normal((10, 3)) for r in ("hand", "block", "bin")}
    flows = []
    for hand, block, _ in path:
        groups = {"hand": hand + shapes["hand"], "block": block + shapes["block"], "bin": goal + shapes["bin"]}
        flows.append(MotionFlow.from_groups({k: v + 0.001 * rng.standard_normal(v.shape) for k, v in groups.items()}))
    successes = np.zeros(len(path), dtype=bool)
    successes[-1] = True
    spec = TaskSpec.from_dict({
        "task": "block_to_bin_placed", "description": "Pick the block up and lower it into the bin.",
        "rois": ["hand", "block", "bin"],
        "subtasks": ["reach_block", "carry_block", "lower_block", "in_bin"],
    })
    stages = np.array([s for _, _, s in path])
    return Demo(bag=Path(f"place_seed{seed}.mcap"), flows=tuple(flows), successes=successes,
                stamps_ns=np.arange(len(path), dtype=np.int64), oracle_stages=stages), spec


def test_rest_activity_is_zero_at_rest_one_in_motion_and_ignores_spikes() -> None:
    t = np.arange(20, dtype=float)
    x = np.where(t < 10, 0.01 * t, 0.09)  # moving, then at rest from frame 9 on
    cents = np.zeros((20, 2, 3))
    cents[:, 0, 0] = x
    cents[14:, 1, 2] = 0.5  # a RoI's points jumping once (tracking slip) while everything rests
    a = rest_activity(cents)
    assert a.shape == (20,) and a.min() >= 0.0 and a.max() <= 1.0
    assert np.all(a[1:8] == 1.0) and np.all(a[11:] == 0.0)
    assert rest_activity(np.zeros((5, 2, 3))).tolist() == [0.0] * 5  # nothing moves: no division by zero
    # A fast phase, then a slower one (80 % of the speed): both count as motion, only rest is cheap.
    two = np.zeros((20, 1, 3))
    two[:, 0, 0] = np.where(t < 10, 0.01 * t, 0.1 + 0.008 * (t - 10))
    assert np.all(rest_activity(two, full_motion=0.7)[1:19] == 1.0)
    assert np.all(rest_activity(two, full_motion=1.0)[11:19] < 0.9)


def test_boundary_cost_moves_a_boundary_to_a_cheap_frame() -> None:
    t = np.arange(30, dtype=float)
    y = np.where(t < 15, t, 15.0)[:, None]  # one kink at 15
    assert segment_piecewise_linear(y, 2) == [0, 15]
    cost = np.full(30, 1e6)
    cost[20] = 0.0
    assert segment_piecewise_linear(y, 2, boundary_cost=cost) == [0, 20]
    cost0 = np.zeros(30)
    cost0[0] = 1e9  # the first piece always starts at 0 and never pays
    assert segment_piecewise_linear(y, 2, boundary_cost=cost0) == [0, 15]
    with pytest.raises(ValueError, match="one entry per frame"):
        segment_piecewise_linear(y, 2, boundary_cost=np.zeros(29))


def test_heuristic_splits_at_the_pauses_not_inside_a_multi_regime_stage() -> None:
    demos, specs = zip(*(_pick_and_place_demo(s) for s in range(4)), strict=True)
    spec = specs[0]
    rested = heuristic_labels(demos, spec)
    plain = heuristic_labels(demos, spec, HeuristicConfig(rest_weight=0.0))
    for d, lab in zip(demos, rested, strict=True):
        for stage in (1, 2):
            found, true = int(np.flatnonzero(lab == stage)[0]), int(np.flatnonzero(d.oracle_stages == stage)[0])
            assert abs(found - true) <= 2, (d.name, stage, found, true)
    assert label_accuracy(rested, demos)["overall"] > label_accuracy(plain, demos)["overall"] + 0.05
    with pytest.raises(ValueError, match="rest_window"):
        HeuristicConfig(rest_window=2)
    with pytest.raises(ValueError, match="rest_weight"):
        HeuristicConfig(rest_weight=-1.0)
