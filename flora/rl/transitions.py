"""Assembling RL transitions from the graph's per-frame messages, exactly, by frame stamp.

Everything the learner needs about a camera frame arrives separately: the measured pose and
gripper width (driver), the flow (tracker), and for every frame after the first the shaped reward
of the transition into it (reward node). All carry the source frame's stamp. The learner acts on
a complete observation and stamps its action with that frame's stamp; the next complete frame
with its reward closes the transition ``(o_t, a_t, r_{t+1}, o_{t+1}, terminated, truncated)``.

In lockstep one frame follows each action, so every frame is a control step. In realtime the
camera runs faster than control: the learner acts on the newest complete frame, and frames that
arrive between two actions are skipped, their shaped rewards added to the transition (the PBRS
terms of consecutive frames telescope, so the sum is the shaping between the two acted frames up
to the per-frame discount).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.rl.observation import build_observation


@dataclass(frozen=True)
class RewardPart:
    reward: float
    success: bool
    done: bool  # the reward node's terminal flag (success ends the episode)


@dataclass(frozen=True)
class Observation:
    stamp_ns: int
    step: int
    vector: np.ndarray


@dataclass(frozen=True)
class Transition:
    obs: np.ndarray
    action: np.ndarray
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    success: bool
    stamp_ns: int  # the stamp of the frame the transition leads to


@dataclass
class AssemblyStats:
    transitions: int = 0
    frames_skipped: int = 0  # complete frames that arrived while an action was pending (realtime)
    stale: int = 0  # parts stamped before the episode or the last acted frame


@dataclass
class _Frame:
    proprio: np.ndarray | None = None
    flow: MotionFlow | None = None
    flow_step: int = -1
    reward: RewardPart | None = None


@dataclass
class TransitionAssembler:
    roi_names: Sequence[str]
    max_steps: int
    stats: AssemblyStats = field(default_factory=AssemblyStats)

    def __post_init__(self) -> None:
        self._frames: dict[int, _Frame] = {}
        self._start_ns: int | None = None
        self._first_flow: MotionFlow | None = None
        self._acted: Observation | None = None
        self._action: np.ndarray | None = None
        self._reward_since_action = 0.0
        self._steps = 0
        self.done = False

    def start_episode(self, start_stamp_ns: int) -> None:
        """A new episode begins with the first frame stamped at or after ``start_stamp_ns``."""
        self._frames = {s: f for s, f in self._frames.items() if s >= start_stamp_ns}
        self._start_ns = start_stamp_ns
        self._first_flow = None
        self._acted = None
        self._action = None
        self._reward_since_action = 0.0
        self._steps = 0
        self.done = False

    def _frame(self, stamp_ns: int) -> _Frame | None:
        # Parts may come before the episode's start is known (the reset reply is slower than the
        # frame): keep them; start_episode() drops what lies before the start.
        if (self._start_ns is not None and stamp_ns < self._start_ns) or (
                self._acted and stamp_ns <= self._acted.stamp_ns):
            self.stats.stale += 1
            return None
        return self._frames.setdefault(stamp_ns, _Frame())

    def add_proprio(self, stamp_ns: int, vector: np.ndarray) -> None:
        frame = self._frame(stamp_ns)
        if frame is not None:
            frame.proprio = np.asarray(vector, np.float32).reshape(-1)

    def add_flow(self, stamp_ns: int, step: int, flow: MotionFlow) -> None:
        frame = self._frame(stamp_ns)
        if frame is not None:
            frame.flow, frame.flow_step = flow, step

    def add_reward(self, stamp_ns: int, reward: float, success: bool, done: bool) -> None:
        frame = self._frame(stamp_ns)
        if frame is not None:
            frame.reward = RewardPart(float(reward), bool(success), bool(done))

    def _complete(self, frame: _Frame) -> bool:
        if frame.proprio is None or frame.flow is None:
            return False
        return self._acted is None or frame.reward is not None  # every frame but the first has a reward

    def poll(self) -> tuple[Observation | None, Transition | None]:
        """Take the newest complete frame.

        Returns the observation to act on (None while waiting or once the episode is over) and the
        transition that frame closed (None for the episode's first frame, or when no action was taken)."""
        if self.done:
            return None, None
        ready = sorted(s for s, f in self._frames.items() if self._complete(f))
        if not ready:
            return None, None
        newest = ready[-1]
        for stamp in ready[:-1]:  # realtime: complete frames that came while the action was out
            skipped = self._frames.pop(stamp)
            if skipped.reward is not None:
                self._reward_since_action += skipped.reward.reward
            self.stats.frames_skipped += 1
        frame = self._frames.pop(newest)
        assert frame.flow is not None and frame.proprio is not None
        if self._first_flow is None:
            self._first_flow = frame.flow
        current = Observation(newest, frame.flow_step,
                              build_observation(frame.proprio, frame.flow, self.roi_names, self._first_flow))
        closed = None
        if self._acted is not None and self._action is not None and frame.reward is not None:
            self._steps += 1
            terminated = frame.reward.done
            truncated = not terminated and self._steps >= self.max_steps
            closed = Transition(self._acted.vector, self._action, self._reward_since_action + frame.reward.reward,
                                current.vector, terminated, truncated, frame.reward.success, newest)
            self.stats.transitions += 1
            self.done = terminated or truncated
        self._acted, self._action, self._reward_since_action = current, None, 0.0
        return (None if self.done else current), closed

    @property
    def last_stamp_ns(self) -> int:
        """The stamp of the last frame acted on (or the episode's start)."""
        if self._acted is not None:
            return self._acted.stamp_ns
        return self._start_ns or 0

    def act(self, stamp_ns: int, action: np.ndarray) -> None:
        """Record the action taken on the frame stamped ``stamp_ns`` (the one :meth:`poll` returned)."""
        if self._acted is None or self._acted.stamp_ns != stamp_ns:
            raise ValueError(f"no observation at stamp {stamp_ns} is waiting for an action")
        self._action = np.asarray(action, np.float32).reshape(-1)
