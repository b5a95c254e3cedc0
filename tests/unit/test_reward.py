"""Episode scoring: the program runs per frame with o_0 fixed, PBRS-MS shapes it, failures are marked, not fatal."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from flora.artifact import RewardArtifact
from flora.potential import ParameterSpec, PotentialProgram
from flora.reward import EpisodePotential, score_episode
from flora.shaping import shape_trajectory
from tests.builders import make_flow

REACH = """
def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "object")
    d0 = distance(o_0, "gripper", "object")
    return progress(d, d0, theta["goal"]), 0
"""
FRAGILE = """
def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "object")
    if d < theta["goal"] + 0.05:
        return np.nan, 0
    return 1.0 - d, 0
"""


def artifact(source: str) -> RewardArtifact:
    program = PotentialProgram("reach", source, (ParameterSpec("goal", 0.0, 0.2, 0.02),))
    return RewardArtifact(program=program, theta={"goal": 0.02}, gamma=0.99, num_milestones=4, phi_max=1.0,
                          bonuses=0.25, roi_spec={"names": ["gripper", "object"]})


def approach(steps: int) -> list:
    return [make_flow({"gripper": [0.4 - 0.4 * t / (steps - 1) + 0.02, 0.0, 0.1], "object": [0.0, 0.0, 0.1]})
            for t in range(steps)]


def raw_potentials(art: RewardArtifact, flows: list) -> list[float]:
    pot = EpisodePotential(art, median_frames=1)
    return [pot.start(flows[0]).potential] + [pot(f).potential for f in flows[1:]]


def test_scores_match_the_program_and_pbrs_ms_exactly() -> None:
    flows, art = approach(11), artifact(REACH)
    rows = score_episode(art, flows, [False] * 10 + [True])
    assert [r.step for r in rows] == list(range(11))
    potentials = [r.potential for r in rows]
    raw = raw_potentials(art, flows)
    # The reported potential is the causal median of the program's last 3 values (flora.reward).
    assert potentials == pytest.approx([float(np.median(raw[max(0, t - 2):t + 1])) for t in range(11)])
    assert potentials[0] == pytest.approx(0.0) and raw[-1] > 0.95 and potentials[-1] > 0.85
    assert all(b >= a for a, b in itertools.pairwise(potentials))  # approaching: monotone
    expected = shape_trajectory(art.shaping_config(), potentials, env_rewards=[0.0] * 9 + [1.0], terminal_last=True)
    np.testing.assert_allclose([r.reward for r in rows[1:]], expected["reward"])
    assert [r.milestone for r in rows[1:]] == expected["milestone"].tolist()
    assert rows[-1].env_reward == 1.0 and all(r.valid for r in rows)


def test_scoring_stops_at_the_terminal_success() -> None:
    rows = score_episode(artifact(REACH), approach(8), [False, False, False, True, True, True, True, True])
    assert len(rows) == 4


def test_a_failing_program_keeps_the_last_valid_potential_and_says_why() -> None:
    rows = score_episode(artifact(FRAGILE), approach(11), [False] * 11)
    bad = [r for r in rows if not r.valid]
    assert bad, "the program returns NaN near the object"
    assert all("NaN" in r.error for r in bad)
    last_good = [r for r in rows if r.valid][-1]
    assert all(r.potential == last_good.potential for r in bad)
    assert all(np.isfinite(r.reward) for r in rows)


def test_potential_needs_a_first_frame() -> None:
    with pytest.raises(RuntimeError, match="start"):
        EpisodePotential(artifact(REACH))(approach(2)[0])


def test_mismatched_lengths() -> None:
    with pytest.raises(ValueError, match="2 flows but 1 success"):
        score_episode(artifact(REACH), approach(2), [False])


def test_a_one_frame_glitch_neither_dips_nor_unlocks_a_milestone() -> None:
    # Re-seeded points can throw a program's value for one frame; the median keeps it out of the
    # reward, so no PBRS pair of big rewards and no milestone bonus locked in by a spike.
    flows, art = approach(11), artifact(REACH)
    glitchy = list(flows)
    glitchy[4] = flows[10]  # one frame where the gripper seems to be at the object
    rows = score_episode(art, glitchy, [False] * 11)
    raw = raw_potentials(art, glitchy)
    assert raw[4] > 0.95  # the program itself sees the spike
    smooth = [r.potential for r in rows]
    assert max(smooth[:6]) < 0.6 and all(b >= a - 1e-12 for a, b in itertools.pairwise(smooth))
    assert rows[5].milestone <= 2  # the spike did not unlock milestones 3 and 4


def test_median_frames_must_be_positive() -> None:
    with pytest.raises(ValueError, match="median_frames"):
        EpisodePotential(artifact(REACH), median_frames=0)


STAGED = """
def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "object")
    d0 = distance(o_0, "gripper", "object")
    p = progress(d, d0, theta["goal"])
    stage = 3 if p > 0.9 else (1 if p > 0.3 else 0)
    return p, stage
"""


def test_a_confirmed_success_needs_the_programs_last_stage() -> None:
    from flora.reward import EpisodeReward

    art = artifact(STAGED)  # 4 milestones: stages 0..3, the last is 3
    reward = EpisodeReward(art, confirm_success=True)
    plain = EpisodeReward(art)
    for r in (reward, plain):
        r.start(0.0)
    # A success signal in stage 1 (a fooled classifier) is refused: no R, not terminal, counted.
    refused, paid = reward.step(0.4, True, stage=1), plain.step(0.4, True, stage=1)
    assert refused.env_reward == 0.0 and not reward.done and reward.refused == 1
    assert paid.env_reward == 1.0 and plain.done
    unsignalled = EpisodeReward(art)
    unsignalled.start(0.0)
    assert refused.reward == pytest.approx(unsignalled.step(0.4, False).reward)
    accepted = reward.step(0.95, True, stage=3)
    assert accepted.env_reward == 1.0 and reward.done
    with pytest.raises(ValueError, match="stage"):
        EpisodeReward(art, confirm_success=True).step(0.5, True)
    assert EpisodeReward(art, confirm_success=True).confirmed(False, None) is False  # no success: nothing to check
    # Offline scoring refuses the same frames the node would.
    flows = approach(11)
    successes = [False, False, False, True] + [False] * 6 + [True]
    rows = score_episode(art, flows, successes, confirm_success=True)
    assert len(rows) == 11 and rows[3].env_reward == 0.0 and rows[3].stage < 3
    assert rows[-1].env_reward == 1.0 and rows[-1].stage == 3
    assert len(score_episode(art, flows, successes)) == 4  # unconfirmed: the early signal ends it
