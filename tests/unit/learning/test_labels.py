"""Stage labels: the flow-event heuristic, the oracle, label files, accuracy against the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.learning.labels import (
    HeuristicConfig,
    LabelError,
    file_labels,
    heuristic_labels,
    label_accuracy,
    make_labels,
    oracle_labels,
    segment_piecewise_linear,
)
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
