"""From motion flows to shaped rewards, one episode at a time — the online nodes and offline scoring share it.

:class:`EpisodePotential` runs an artifact's program on each flow of an episode (``o_0`` is the
first flow), :class:`EpisodeReward` turns the potentials and the sparse success signal into
PBRS-MS rewards, and :func:`score_episode` composes both over a recorded episode. The
``potential`` node calls the first, the ``reward`` node the second, ``flora reward score`` the
third, so a recorded episode is scored exactly as it would have been live.

A program that fails on a frame (raises, times out, returns NaN) does not stop anything: that
frame's potential is the last valid one, marked invalid with the error, so the reward stays
defined and a person can see where the program broke.

The potential of a frame is the median of the program's values on it and the
``POTENTIAL_MEDIAN_FRAMES - 1`` frames before it (fewer at an episode's start): causal, one frame
of lag for a step change. Why: re-seeding lost points makes a program over point sets dip or spike
for a single frame (±0.2 of φ_max on box_open when the fingers close over the handle), PBRS pays
each such frame twice (down, then up), and a spike across a milestone threshold unlocks that
milestone's bonus for good. Measured (``bench/rl_sim.py``, box_open, the same learned artifact,
12k env steps): without the median RLPD reached 16–17/20 by 2k–6k env steps and then collapsed;
with it (see README Performance for the curve) the critic's TD targets are steadier.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flora.artifact import RewardArtifact
from flora.flow.motion_flow import MotionFlow
from flora.potential import ProgramError
from flora.shaping import PBRSMS, ShapedStep

POTENTIAL_MEDIAN_FRAMES = 3
"""Frames (this one and the ones before) whose program values the reported potential is the median of."""


@dataclass(frozen=True)
class PotentialValue:
    potential: float
    stage: int
    valid: bool = True
    error: str = ""


class EpisodePotential:
    """φ(o_t, o_0; θ) for the frames of one episode."""

    def __init__(self, artifact: RewardArtifact, median_frames: int = POTENTIAL_MEDIAN_FRAMES) -> None:
        if median_frames < 1:
            raise ValueError(f"median_frames must be >= 1, got {median_frames}")
        self.artifact = artifact
        self.program = artifact.compile()
        self.theta = dict(artifact.theta)
        self.median_frames = int(median_frames)
        self._o0: MotionFlow | None = None
        self._recent: list[float] = []
        self._last = PotentialValue(0.0, 0, valid=False, error="no frame yet")

    def start(self, flow0: MotionFlow) -> PotentialValue:
        self._o0 = flow0
        self._recent = []
        self._last = PotentialValue(0.0, 0, valid=False, error="first frame failed")
        return self(flow0)

    def __call__(self, flow: MotionFlow) -> PotentialValue:
        if self._o0 is None:
            raise RuntimeError("EpisodePotential.start(flow0) must come first")
        try:
            potential, stage = self.program(flow, self._o0, self.theta)
        except ProgramError as exc:
            self._last = PotentialValue(self._last.potential, self._last.stage, valid=False, error=str(exc))
            return self._last
        self._recent = [*self._recent, float(potential)][-self.median_frames:]
        self._last = PotentialValue(float(np.median(self._recent)), stage)
        return self._last


class EpisodeReward:
    """PBRS-MS over one episode: potentials and success in, shaped rewards out.

    ``terminate_on_success``: success ends the episode (the sim's default and the real arm's),
    so the success step is terminal and its shaping uses the absorbing-state convention.

    ``confirm_success``: a success signal counts only on a frame the program puts in its last stage
    (``stage >= num_milestones - 1``); any other is refused (counted in ``refused``) and the episode
    goes on. For a success source that can be wrong — a classifier trained on a few demos' frames —
    the program's stage is a second witness. Why, measured (``bench/rl_sim.py --success classifier``,
    box_open, session 14): RLPD found, within 2k env steps, a pose beside the closed box that the
    classifier calls success and ended every episode there, with the sparse reward and with FLORA's,
    whose potential there was still in its first stage.
    """

    def __init__(self, artifact: RewardArtifact, terminate_on_success: bool = True,
                 confirm_success: bool = False) -> None:
        self.shaper: PBRSMS = artifact.make_shaper()
        self.terminate_on_success = terminate_on_success
        self.confirm_success = confirm_success
        self.final_stage = int(artifact.num_milestones) - 1
        self.done = False
        self.refused = 0  # success signals refused this episode (confirm_success)

    def start(self, phi0: float) -> None:
        self.shaper.reset(phi0)
        self.done = False
        self.refused = 0

    def confirmed(self, success: bool, stage: int | None) -> bool:
        """``success`` as this reward counts it (see ``confirm_success``); ``stage`` is the frame's."""
        if not self.confirm_success or not success:
            return bool(success)
        if stage is None:
            raise ValueError("confirm_success: the frame's stage is needed to confirm a success")
        if int(stage) >= self.final_stage:
            return True
        self.refused += 1
        return False

    def step(self, potential: float, success: bool, stage: int | None = None) -> ShapedStep:
        """The transition into a frame with this ``potential``; ``stage`` is needed with ``confirm_success``."""
        success = self.confirmed(success, stage)
        terminal = bool(success and self.terminate_on_success)
        result = self.shaper.step(potential, env_reward=float(success), terminal=terminal)
        self.done = terminal
        return result


@dataclass(frozen=True)
class ScoredStep:
    step: int
    potential: float
    stage: int
    milestone: int
    reward: float
    local: float
    global_: float
    env_reward: float
    valid: bool
    error: str


def score_episode(artifact: RewardArtifact, flows: Sequence[MotionFlow], successes: Sequence[bool],
                  terminate_on_success: bool = True, confirm_success: bool = False) -> list[ScoredStep]:
    """Per-step potential, stage, milestone and shaped reward of one recorded episode.

    Row 0 is the first frame (no transition yet: reward 0); row t scores the transition into frame t.
    Scoring stops after a terminal (successful) step, as the episode did; with ``confirm_success`` a
    success outside the program's last stage is refused there, as the reward node refuses it.
    """
    if len(flows) != len(successes):
        raise ValueError(f"{len(flows)} flows but {len(successes)} success flags")
    if not flows:
        return []
    potential = EpisodePotential(artifact)
    reward = EpisodeReward(artifact, terminate_on_success, confirm_success)
    first = potential.start(flows[0])
    reward.start(first.potential)
    rows = [ScoredStep(0, first.potential, first.stage, 0, 0.0, 0.0, 0.0, 0.0, first.valid, first.error)]
    for t in range(1, len(flows)):
        value = potential(flows[t])
        shaped = reward.step(value.potential, bool(successes[t]), value.stage)
        rows.append(ScoredStep(t, value.potential, value.stage, shaped.milestone, shaped.reward, shaped.local,
                               shaped.global_, shaped.env_reward, value.valid, value.error))
        if reward.done:
            break
    return rows
