"""Assembling RL transitions from the graph's per-frame messages, exactly, by frame stamp.

Everything the learner needs about a camera frame arrives separately: the measured pose and
gripper width (driver), the flow (tracker), and for every frame after the first the shaped reward
of the transition into it (reward node). All carry the source frame's stamp (a real arm's pose
may carry its own: ``proprio_slop_ns`` pairs a frame with the pose nearest its stamp). The learner
acts on a complete observation and stamps its action with that frame's stamp; the next complete
frame with its reward closes the transition ``(o_t, a_t, r_{t+1}, o_{t+1}, terminated, truncated)``.

In lockstep one frame follows each action, so every frame is a control step. In realtime the
camera runs faster than control: the learner acts on the newest complete frame, and frames that
arrive between two actions are skipped, their shaped rewards added to the transition (the PBRS
terms of consecutive frames telescope, so the sum is the shaping between the two acted frames up
to the per-frame discount). The reward of a skipped frame is added even when the frame itself is
incomplete (its flow or pose never came): the reward node scores each frame against the last one
it scored, so only the full sum of the rewards it published telescopes. :class:`AssemblyStats`
keeps the books per episode (what was skipped, summed, incomplete or stale).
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
    """What happened to the frames of one episode (reset by :meth:`TransitionAssembler.start_episode`)."""

    transitions: int = 0
    frames_skipped: int = 0  # complete frames that arrived while an action was pending (realtime)
    frames_incomplete: int = 0  # frames older than the one acted on that never got all their parts
    rewards_summed: int = 0  # rewards of skipped or incomplete frames added into a transition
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
    proprio_slop_ns: int = 0
    """0: the pose carries the camera frame's stamp (the sim publishes both per frame). > 0: a real arm's
    state comes at its own rate with its own stamps; a frame takes the pose nearest its stamp within this."""
    max_pending: int = 512
    """Frames (and, with a slop, poses) kept waiting for their parts; the oldest beyond this are dropped."""

    def __post_init__(self) -> None:
        self._frames: dict[int, _Frame] = {}
        self._poses: dict[int, np.ndarray] = {}  # proprio_slop_ns > 0: recent poses by their own stamps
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
        self.stats = AssemblyStats()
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
        frame = self._frames.setdefault(stamp_ns, _Frame())
        while len(self._frames) > self.max_pending:  # e.g. poses of a sim running on between episodes
            del self._frames[min(self._frames)]
        return frame

    def add_proprio(self, stamp_ns: int, vector: np.ndarray) -> None:
        vector = np.asarray(vector, np.float32).reshape(-1)
        if self.proprio_slop_ns > 0:
            self._poses[stamp_ns] = vector
            while len(self._poses) > self.max_pending:
                del self._poses[min(self._poses)]
            return
        frame = self._frame(stamp_ns)
        if frame is not None:
            frame.proprio = vector

    def _match_poses(self) -> None:
        """With a slop: give every frame that has its flow the pose nearest its stamp, if one is close enough."""
        if not self._poses:
            return
        stamps = np.fromiter(self._poses, np.int64, len(self._poses))
        for stamp, frame in self._frames.items():
            if frame.proprio is None and frame.flow is not None:
                nearest = int(stamps[np.argmin(np.abs(stamps - stamp))])
                if abs(nearest - stamp) <= self.proprio_slop_ns:
                    frame.proprio = self._poses[nearest]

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
        if self.proprio_slop_ns > 0:
            self._match_poses()
        ready = sorted(s for s, f in self._frames.items() if self._complete(f))
        if not ready:
            return None, None
        newest = ready[-1]
        for stamp in sorted(s for s in self._frames if s < newest):
            # Realtime: frames that came while the action was out (complete: skipped; else incomplete).
            older = self._frames.pop(stamp)
            if self._complete(older):
                self.stats.frames_skipped += 1
            else:
                self.stats.frames_incomplete += 1
            if older.reward is not None and self._acted is not None:
                self._reward_since_action += older.reward.reward
                self.stats.rewards_summed += 1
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
