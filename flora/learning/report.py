"""The learning report: one PNG with the learned potential, stage and shaped reward of every demo.

Per demo (one row): the potential p_t with the PBRS-MS milestone thresholds; the predicted stage
against the labels (and the sim's true stage when the bag has it); the shaped reward R'_t from
:func:`flora.reward.score_episode` — the same evaluation the reward node runs online. A last panel
shows the search: every candidate's selection value v_k (J per demo on D_demo, with the
invariance check of :mod:`flora.learning.search`) by iteration, and the best so far.
Rendered with matplotlib's Agg back end (no display needed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flora.artifact import RewardArtifact
from flora.learning.dataset import Demo
from flora.learning.search import SearchResult
from flora.learning.task_spec import TaskSpec

__all__ = ["write_report"]


def write_report(path: str | Path, artifact: RewardArtifact, spec: TaskSpec, demos: Sequence[Demo],
                 labels: Sequence[np.ndarray], roles: Sequence[str], result: SearchResult | None = None) -> Path:
    """Draw the report (module docstring) to ``path``; ``roles`` says "train"/"val" per demo."""
    from flora.figures import pyplot, save_figure

    plt = pyplot()

    from flora.reward import score_episode

    path = Path(path)
    rows = len(demos) + (1 if result is not None else 0)
    fig, axes = plt.subplots(rows, 3, figsize=(15, 2.6 * rows), squeeze=False)
    thresholds = [(k + 1) / artifact.num_milestones * artifact.phi_max for k in range(artifact.num_milestones)]
    for i, (demo, lab, role) in enumerate(zip(demos, labels, roles, strict=True)):
        scored = score_episode(artifact, list(demo.flows), list(demo.successes))
        t = np.array([r.step for r in scored])
        pot = np.array([r.potential for r in scored])
        stage = np.array([r.stage for r in scored])
        reward = np.array([r.reward for r in scored])
        ax = axes[i, 0]
        ax.plot(t, pot, color="tab:blue", lw=1.8)
        for th in thresholds:
            ax.axhline(th, color="0.85", lw=0.8, zorder=0)
        ax.set_ylim(-0.05, artifact.phi_max * 1.05)
        ax.set_ylabel("potential p_t")
        ax.set_title(f"{demo.name} ({role}){' — success' if demo.succeeded else ''}", fontsize=9, loc="left")
        ax = axes[i, 1]
        ax.step(np.arange(len(lab)), lab, where="post", color="0.5", lw=3, alpha=0.5, label="label")
        if demo.oracle_stages is not None:
            ax.step(np.arange(demo.length), demo.oracle_stages, where="post", color="tab:green", lw=1, ls="--",
                    label="sim truth")
        ax.step(t, stage, where="post", color="tab:orange", lw=1.5, label="predicted")
        ax.set_yticks(range(spec.num_stages), [s.name for s in spec.subtasks], fontsize=7)
        ax.set_ylim(-0.3, spec.num_stages - 0.7)
        if i == 0:
            ax.legend(fontsize=7, loc="lower right")
        ax = axes[i, 2]
        ax.bar(t, reward, color=np.where(reward >= 0, "tab:green", "tab:red"), width=0.9)
        ax.axhline(0, color="0.3", lw=0.6)
        ax.set_ylabel("shaped reward R'_t")
        for a in axes[i]:
            a.set_xlabel("step", fontsize=8)
            a.tick_params(labelsize=7)
    if result is not None:
        ax = axes[-1, 0]
        its = np.array([r.iteration for r in result.history])
        vals = np.array([r.value if math.isfinite(r.value) else np.nan for r in result.history])
        jitter = np.linspace(-0.15, 0.15, max(len(its), 1))[: len(its)]
        ax.scatter(its + 1 + jitter, vals, s=14, color="tab:blue", label="candidates")
        ax.plot(np.arange(1, len(result.best_per_iteration) + 1), result.best_per_iteration, color="tab:red",
                marker="o", label="best so far")
        ax.set_xlabel("iteration")
        ax.set_ylabel("selection value v_k")
        ax.legend(fontsize=7)
        ax.set_title(f"search: {len(result.history)} candidates in {result.seconds:.0f} s", fontsize=9, loc="left")
        axes[-1, 1].axis("off")
        axes[-1, 2].axis("off")
        text = f"{artifact.program.name}\n{artifact.program.description}"
        axes[-1, 1].text(0.0, 1.0, _wrap(text, 110), va="top", fontsize=7, family="monospace",
                         transform=axes[-1, 1].transAxes)
    return save_figure(fig, path, f"FLORA reward for {spec.task}", dpi=90, title_size=11)


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.fill(line, width) for line in text.splitlines())
