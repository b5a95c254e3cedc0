"""Transitions assembled from per-frame parts, by stamp, whatever order the parts arrive in."""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest

from flora.rl.observation import FEATURES_PER_ROI
from flora.rl.transitions import TransitionAssembler
from tests.builders import make_flow

MS = 1_000_000
ROIS = ("gripper", "object")


def flow(t: int):
    return make_flow({"gripper": [0.1 * t, 0.0, 0.2], "object": [0.5, 0.0, 0.05]})


def deliver(asm: TransitionAssembler, stamp: int, step: int, reward: float | None, order_seed: int,
            done: bool = False) -> None:
    parts = [lambda: asm.add_proprio(stamp, np.full(4, step, np.float32)),
             lambda: asm.add_flow(stamp, step, flow(step))]
    if reward is not None:
        parts.append(lambda: asm.add_reward(stamp, reward, success=done, done=done))
    random.Random(order_seed).shuffle(parts)
    for part in parts:
        part()


@pytest.mark.parametrize("seed", range(5))
def test_lockstep_episode_gives_one_transition_per_step(seed: int) -> None:
    asm = TransitionAssembler(ROIS, max_steps=100)
    start = 1000 * MS
    asm.start_episode(start)
    deliver(asm, start, 0, None, seed)
    obs, closed = asm.poll()
    assert obs is not None and obs.step == 0 and closed is None
    assert obs.vector.shape == (4 + FEATURES_PER_ROI * len(ROIS),)
    transitions = []
    for step in range(1, 6):
        asm.act(obs.stamp_ns, np.array([step, 0, 0, 0], np.float32))
        assert asm.poll() == (None, None)  # waiting for the frame the action causes
        deliver(asm, start + step * 100 * MS, step, reward=0.1 * step, order_seed=seed + step, done=step == 5)
        obs, closed = asm.poll()
        transitions.append(closed)
        assert (obs is None) == (step == 5)
    assert [t.reward for t in transitions] == pytest.approx([0.1 * s for s in range(1, 6)])
    assert [t.action[0] for t in transitions] == [1, 2, 3, 4, 5]
    for a, b in itertools.pairwise(transitions):
        np.testing.assert_array_equal(a.next_obs, b.obs)  # chained exactly
    assert transitions[-1].terminated and transitions[-1].success
    assert not any(t.terminated or t.truncated for t in transitions[:-1])
    assert asm.done and asm.poll() == (None, None)


def test_time_limit_truncates_without_terminating() -> None:
    asm = TransitionAssembler(ROIS, max_steps=2)
    asm.start_episode(0)
    deliver(asm, 0, 0, None, 0)
    obs, _ = asm.poll()
    closed = []
    for step in (1, 2):
        asm.act(obs.stamp_ns, np.zeros(4))
        deliver(asm, step * 100 * MS, step, 0.0, step)
        obs, transition = asm.poll()
        closed.append(transition)
    assert closed[-1].truncated and not closed[-1].terminated and asm.done and obs is None


def test_realtime_skips_frames_between_actions_and_sums_their_rewards() -> None:
    asm = TransitionAssembler(ROIS, max_steps=100)
    asm.start_episode(0)
    deliver(asm, 0, 0, None, 0)
    obs, _ = asm.poll()
    asm.act(obs.stamp_ns, np.ones(4))
    for k in (1, 2, 3):  # three camera frames arrive before the learner looks again
        deliver(asm, k * 33 * MS, k, 0.5, k)
    next_obs, closed = asm.poll()
    assert next_obs.step == 3 and closed.reward == pytest.approx(1.5)
    assert asm.stats.frames_skipped == 2


def test_parts_of_the_previous_episode_or_earlier_frames_are_stale() -> None:
    asm = TransitionAssembler(ROIS, max_steps=100)
    asm.start_episode(10 * MS)
    asm.add_flow(5 * MS, 0, flow(0))
    assert asm.stats.stale == 1 and asm.poll() == (None, None)


def test_acting_on_a_frame_that_is_not_waiting_is_refused() -> None:
    asm = TransitionAssembler(ROIS, max_steps=100)
    asm.start_episode(0)
    with pytest.raises(ValueError, match="no observation at stamp 7"):
        asm.act(7, np.zeros(4))


def test_realtime_sums_the_rewards_of_incomplete_frames_and_keeps_per_episode_books() -> None:
    asm = TransitionAssembler(ROIS, max_steps=100)
    asm.start_episode(0)
    deliver(asm, 0, 0, None, 0)
    obs, _ = asm.poll()
    asm.act(obs.stamp_ns, np.ones(4))
    asm.add_proprio(33 * MS, np.full(4, 1, np.float32))  # frame 1: its flow never comes, its reward does
    asm.add_reward(33 * MS, 0.25, success=False, done=False)
    deliver(asm, 66 * MS, 2, 0.5, 2)  # frame 2: complete, skipped
    obs, closed = asm.poll()
    # The newest complete frame closes the transition, with every reward the reward node published
    # since the action (frame 1's too): the shaping telescopes.
    assert obs.step == 2 and closed.stamp_ns == 66 * MS and closed.reward == pytest.approx(0.75)
    asm.act(66 * MS, np.ones(4))
    deliver(asm, 99 * MS, 3, 1.0, 3)
    _, closed = asm.poll()
    assert closed.reward == pytest.approx(1.0)
    s = asm.stats
    assert (s.transitions, s.frames_skipped, s.frames_incomplete, s.rewards_summed) == (2, 0, 1, 1)
    asm.start_episode(200 * MS)
    assert asm.stats.transitions == 0  # the books are per episode



def test_with_a_slop_frames_take_the_nearest_pose_of_an_arm_on_its_own_clock() -> None:
    asm = TransitionAssembler(ROIS, max_steps=100, proprio_slop_ns=20 * MS)
    asm.start_episode(0)
    for t in range(0, 200, 7):  # the arm's state at ~140 Hz, never on a camera stamp
        asm.add_proprio(t * MS + 1, np.full(4, t, np.float32))
    asm.add_flow(100 * MS, 0, flow(0))
    obs, _ = asm.poll()
    assert obs is not None and obs.vector[0] == 98  # the pose stamped 98 ms + 1 ns, nearest to 100 ms
    asm.act(obs.stamp_ns, np.zeros(4))
    asm.add_flow(300 * MS, 1, flow(1))  # no pose within 20 ms of 300 ms yet: the frame waits
    asm.add_reward(300 * MS, 0.5, success=False, done=False)
    assert asm.poll() == (None, None)
    asm.add_proprio(310 * MS, np.full(4, 310, np.float32))
    obs, closed = asm.poll()
    assert obs.vector[0] == 310 and closed.reward == pytest.approx(0.5)
