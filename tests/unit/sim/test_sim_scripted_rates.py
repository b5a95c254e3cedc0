"""Acceptance: the scripted demonstrators succeed on >= 95% of 20 seeds per task and variant.

Slow (about a minute of physics); the contract test covers two seeds of every variant quickly.
The same table is printed by ``python -m flora.sim.rates``.
"""

from __future__ import annotations

import json

import pytest

from flora.sim import TASKS, VARIANTS
from flora.sim.rates import main, success_rates


@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_scripted_success_rate_on_20_seeds_of_every_variant(task):
    table = success_rates([task], list(VARIANTS), list(range(20)))
    for variant, row in table[task].items():
        assert row["success_rate"] >= 0.95, f"{task}/{variant}: {row}"


def test_the_rates_command_prints_a_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "rates.json"
    assert main(["--tasks", "box_open", "--variants", "default", "--seeds", "1", "--out", str(out)]) == 0
    assert "box_open" in capsys.readouterr().out
    table = json.loads(out.read_text())
    assert table["box_open"]["default"]["success_rate"] == 1.0
