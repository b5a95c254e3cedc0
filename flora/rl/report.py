"""The training report of a run: success and return against wall-clock time and env steps, a
success-rate table, and the shaped-reward curves of a few rollouts (from the learner's CSV logs).

Invalid episodes (``valid`` = 0 in ``episodes.csv``: a lost camera, a restarted reward node, …) were
never trained on, and their success and return say nothing about the policy: the table and the plot
leave them out, and :func:`invalid_count` says how many there were.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def is_valid(row: dict[str, str]) -> bool:
    """An episode row the learner trained on (rows written before the ``valid`` column count as valid)."""
    return row.get("valid", "1") not in ("0", "False", "false")


def invalid_count(rows: list[dict[str, str]]) -> int:
    return sum(not is_valid(r) for r in rows)


def success_table(rows: list[dict[str, str]], blocks: int = 5) -> list[tuple[str, int, int, float]]:
    """(env steps range, episodes, successes, mean return) for consecutive blocks of valid episodes."""
    rows = [r for r in rows if is_valid(r)]
    if not rows:
        return []
    out = []
    for chunk in np.array_split(np.arange(len(rows)), min(blocks, len(rows))):
        part = [rows[i] for i in chunk]
        first = int(part[0]["env_steps"]) - int(part[0]["steps"])
        span = f"{first}–{int(part[-1]['env_steps'])}"
        out.append((span, len(part), sum(int(r["success"]) for r in part),
                    float(np.mean([float(r["return"]) for r in part]))))
    return out


def plot_run(run_dir: Path, out: Path, title: str, rollouts: int = 3) -> Path:
    from flora.figures import pyplot, save_figure

    plt = pyplot()

    episodes = [r for r in read_csv(run_dir / "episodes.csv") if is_valid(r)]
    steps = read_csv(run_dir / "steps.csv") if (run_dir / "steps.csv").exists() else []
    env_steps = np.array([int(r["env_steps"]) for r in episodes])
    wall = np.array([float(r["wall_s"]) for r in episodes]) / 60.0
    success = np.array([int(r["success"]) for r in episodes], float)
    returns = np.array([float(r["return"]) for r in episodes])
    window = max(1, min(10, len(episodes)))
    rate = np.convolve(success, np.ones(window) / window, mode="full")[: len(success)]
    rate /= np.minimum(np.arange(1, len(success) + 1), window) / window
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for ax, x, label in ((axes[0, 0], env_steps, "env steps"), (axes[0, 1], wall, "wall-clock minutes")):
        ax.plot(x, rate, color="tab:green")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(label)
        ax.set_ylabel(f"success rate (last {window} episodes)")
    axes[1, 0].plot(env_steps, returns, ".", color="tab:blue")
    axes[1, 0].set_xlabel("env steps")
    axes[1, 0].set_ylabel("episode return (shaped)")
    kept = {int(r["episode"]) for r in episodes}
    last = sorted({int(r["episode"]) for r in steps} & kept)[-rollouts:]
    for episode in last:
        curve = [float(r["reward"]) for r in steps if int(r["episode"]) == episode]
        axes[1, 1].plot(curve, label=f"episode {episode}")
    axes[1, 1].set_xlabel("step")
    axes[1, 1].set_ylabel("shaped reward R'_t")
    if last:
        axes[1, 1].legend()
    return save_figure(fig, out, title)
