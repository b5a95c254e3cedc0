"""Options of offline reward learning (``flora learn``), kept free of heavy imports so ``--help`` stays instant."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["LearnConfig"]


def _opt(help_text: str, **kw: Any) -> Any:
    """A dataclass field whose help text becomes the CLI option's ``--help``."""
    return field(metadata={"help": help_text}, **kw)


@dataclass(frozen=True)
class LearnConfig:
    """Options of ``flora learn``; each field is one CLI option (``--iterations`` for ``iterations``)."""

    proposer: str = _opt("outer loop: 'symbolic' (offline program search, default) or 'llm'", default="symbolic")
    labels: str = _opt("stage labels: heuristic, oracle (sim bags), vlm, or a labels file (YAML/CSV)",
                       default="heuristic")
    seed: int = _opt("seed of the split, the proposer and BO", default=0)
    iterations: int = _opt("N: outer-loop iterations", default=4)
    candidates: int = _opt("K: programs proposed per iteration", default=6)
    top_m: int = _opt("m: size of the reflection set", default=3)
    bo_budget: int = _opt("objective evaluations of the BO inner loop per candidate", default=16)
    gamma: float = _opt("discount γ of PBRS-MS and C_pbrs (must equal the learner's)", default=0.99)
    bonus: float = _opt("milestone bonus R̂_k (each of the K milestones)", default=0.1)
    min_demos: int = _opt("fewest usable demonstrations to learn from", default=3)
    train_fraction: float = _opt("share of demonstrations in the training split", default=0.6)
    reach_check_weight: float = _opt("weight of the reach check (a gripper ending 20 cm beside the first "
                                     "stage's target must not complete it) in the search; 0: reported only",
                                     default=0.5)
    reach_check_max: float = _opt("the search chooses a candidate whose reach check gain exceeds this only when "
                                  "none stays within it; 1: no gate", default=0.5)
    setback_weight: float = _opt("weight of the setback check (a demo's potential must not fall and stay below "
                                 "its best) in the search; 0: reported only", default=2.0)
