"""From motion flows to shaped rewards, one episode at a time — the online nodes and offline scoring share it.

:class:`EpisodePotential` runs an artifact's program on each flow of an episode (``o_0`` is the
first flow), :class:`EpisodeReward` turns the potentials and the sparse success signal into
PBRS-MS rewards, and :func:`score_episode` composes both over a recorded episode. The
``potential`` node calls the first, the ``reward`` node the second, ``flora reward score`` the
third, so a recorded episode is scored exactly as it would have been live.

A program that fails on a frame (raises, times out, returns NaN) does not stop anything: that
frame's potential is the last valid one, marked invalid with the error, so the reward stays
defined and a person can see where the program broke.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from flora.artifact import RewardArtifact
from flora.flow.motion_flow import MotionFlow
from flora.potential import ProgramError
from flora.shaping import PBRSMS, ShapedStep


@dataclass(frozen=True)
class PotentialValue:
    potential: float
    stage: int
    valid: bool = True
    error: str = ""


class EpisodePotential:
    """φ(o_t, o_0; θ) for the frames of one episode."""

    def __init__(self, artifact: RewardArtifact) -> None:
        self.artifact = artifact
        self.program = artifact.compile()
        self.theta = dict(artifact.theta)
        self._o0: MotionFlow | None = None
        self._last = PotentialValue(0.0, 0, valid=False, error="no frame yet")

    def start(self, flow0: MotionFlow) -> PotentialValue:
        self._o0 = flow0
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
        self._last = PotentialValue(potential, stage)
        return self._last


class EpisodeReward:
    """PBRS-MS over one episode: potentials and success in, shaped rewards out.

    ``terminate_on_success``: success ends the episode (the sim's default and the real arm's),
    so the success step is terminal and its shaping uses the absorbing-state convention.
    """

    def __init__(self, artifact: RewardArtifact, terminate_on_success: bool = True) -> None:
        self.shaper: PBRSMS = artifact.make_shaper()
        self.terminate_on_success = terminate_on_success
        self.done = False

    def start(self, phi0: float) -> None:
        self.shaper.reset(phi0)
        self.done = False

    def step(self, potential: float, success: bool) -> ShapedStep:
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
                  terminate_on_success: bool = True) -> list[ScoredStep]:
    """Per-step potential, stage, milestone and shaped reward of one recorded episode.

    Row 0 is the first frame (no transition yet: reward 0); row t scores the transition into frame t.
    Scoring stops after a terminal (successful) step, as the episode did.
    """
    if len(flows) != len(successes):
        raise ValueError(f"{len(flows)} flows but {len(successes)} success flags")
    if not flows:
        return []
    potential = EpisodePotential(artifact)
    reward = EpisodeReward(artifact, terminate_on_success)
    first = potential.start(flows[0])
    reward.start(first.potential)
    rows = [ScoredStep(0, first.potential, first.stage, 0, 0.0, 0.0, 0.0, 0.0, first.valid, first.error)]
    for t in range(1, len(flows)):
        value = potential(flows[t])
        shaped = reward.step(value.potential, bool(successes[t]))
        rows.append(ScoredStep(t, value.potential, value.stage, shaped.milestone, shaped.reward, shaped.local,
                               shaped.global_, shaped.env_reward, value.valid, value.error))
        if reward.done:
            break
    return rows
