"""Bench results are strict JSON: numpy unwrapped, undefined metrics null, written whole."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flora.eval.results import plain, write_json


def test_plain_unwraps_numpy_paths_and_tuples() -> None:
    value = {"a": np.float32(0.5), 3: (np.int64(2), np.array([1.0, 2.0])), "p": Path("x/y")}
    assert plain(value) == {"a": 0.5, "3": [2, [1.0, 2.0]], "p": "x/y"}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.float64("nan")])
def test_undefined_metrics_are_null(bad: float) -> None:
    assert plain({"rank": bad, "nested": [bad]}) == {"rank": None, "nested": [None]}


def test_write_json_is_strict_and_leaves_no_partial_file(tmp_path: Path) -> None:
    out = write_json(tmp_path / "deep" / "r.json", {"pa": np.float64(0.97), "rank": math.nan})
    assert json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}")) == {
        "pa": 0.97, "rank": None}
    assert [p.name for p in out.parent.iterdir()] == ["r.json"]


def test_a_failed_write_keeps_the_previous_file(tmp_path: Path) -> None:
    out = write_json(tmp_path / "r.json", {"v": 1})
    with pytest.raises(TypeError):
        write_json(out, {"v": object()})  # not JSON data
    assert json.loads(out.read_text()) == {"v": 1}
