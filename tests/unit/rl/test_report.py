"""The training report leaves invalid episodes (never trained on) out of its table and plot."""

from __future__ import annotations

import csv
from pathlib import Path

from flora.rl.report import invalid_count, plot_run, read_csv, success_table

FIELDS = ["episode", "env_steps", "steps", "wall_s", "success", "return", "valid", "invalid_reason"]


def write_episodes(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def episode(i: int, success: int, valid: int = 1) -> dict:
    return {"episode": i, "env_steps": 10 * (i + 1), "steps": 10, "wall_s": float(i), "success": success,
            "return": 1.0 if success else 0.5, "valid": valid, "invalid_reason": "" if valid else "camera lost"}


def test_invalid_episodes_are_left_out_of_the_table(tmp_path):
    write_episodes(tmp_path / "episodes.csv", [episode(0, 0), episode(1, 1, valid=0), episode(2, 1), episode(3, 0)])
    rows = read_csv(tmp_path / "episodes.csv")
    assert invalid_count(rows) == 1
    table = success_table(rows, blocks=1)
    assert [(n, successes) for _, n, successes, _ in table] == [(3, 1)]
    assert table[0][3] == (0.5 + 1.0 + 0.5) / 3


def test_rows_without_a_valid_column_count_as_valid(tmp_path):
    rows = [{k: str(v) for k, v in episode(i, 1).items() if k != "valid"} for i in range(2)]
    assert invalid_count(rows) == 0
    assert success_table(rows, blocks=1)[0][1:3] == (2, 2)


def test_plot_skips_invalid_rollouts(tmp_path):
    write_episodes(tmp_path / "episodes.csv", [episode(0, 0), episode(1, 1, valid=0)])
    with (tmp_path / "steps.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, ["episode", "step", "reward"])
        writer.writeheader()
        writer.writerows({"episode": e, "step": s, "reward": 0.1 * s} for e in (0, 1) for s in range(3))
    out = plot_run(tmp_path, tmp_path / "plot.png", "test")
    assert out.exists() and out.stat().st_size > 0
