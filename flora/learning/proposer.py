"""The outer loop's interface: proposers of program structures, and what they are told (Algorithm 1).

Each iteration the search gives a proposer a :class:`ProposalContext` — the task spec, the text of
the language rules and flow primitives, and the reflection set (the top-m candidates so far with
their optimised θ, train/validation scores and a compact description of their potential curves)
— and asks for K new :class:`~flora.potential.PotentialProgram` s, each with an initial θ (its
parameters' defaults) that warm-starts the BO inner loop. Two proposers implement it: the
offline symbolic search (default) and an LLM over an OpenAI-compatible API.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from flora.learning.task_spec import TaskSpec
from flora.potential import PotentialProgram


@dataclass(frozen=True)
class ScoredCandidate:
    """A candidate after its inner loop: what the reflection set holds."""

    program: PotentialProgram
    theta: Mapping[str, float]
    train_score: float  # J (mean per trajectory) on D_train with the optimised θ
    val_score: float  # J (mean per trajectory) on D_val
    terms: Mapping[str, float] = field(default_factory=dict)  # per-term means, e.g. c_stage, c_prog, c_pbrs
    curve_summary: str = ""  # a few lines describing p_t over the demos (for reflection)
    iteration: int = 0


@dataclass(frozen=True)
class ProposalContext:
    spec: TaskSpec
    language: str  # flora.potential.describe_language()
    primitives: str  # flora.potential.describe_primitives()
    iteration: int
    reflection: Sequence[ScoredCandidate]  # top-m so far, best first
    seen_sources: frozenset[str] = frozenset()  # programs already evaluated (do not propose again)


@dataclass
class ProposalStats:
    """What a proposer did in one call: how many it returned and how many it had to drop, and why."""

    requested: int = 0
    returned: int = 0
    invalid: int = 0
    reasons: list[str] = field(default_factory=list)


class Proposer(Protocol):
    name: str

    def propose(self, context: ProposalContext, k: int, rng: np.random.Generator) -> tuple[
            list[PotentialProgram], ProposalStats]:
        """Up to ``k`` new, statically valid programs (never raises for a bad reply; counts it instead)."""
        ...
