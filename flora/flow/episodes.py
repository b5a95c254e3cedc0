"""Frames to episodes: which camera frame starts, continues or falls outside an episode.

:class:`EpisodeFlow` is the one place that reads ``flora_msgs/EpisodeEvent`` semantics for the
flow: an episode starts with the first frame stamped at or after its START event, and its last
frame is the one stamped at its END event. It drives a :class:`FlowGenerator` accordingly; the
tracker node feeds it live messages, ``flora flow extract`` feeds it a bag, and both publish
what it returns. Without any event (a plain camera bag), the first frame starts episode 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from flora.flow.canonical import CanonicalFrameError
from flora.flow.generator import FlowError, FlowGenerator, StaleFrameError
from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import RelocationError

EPISODE_START, EPISODE_END = 0, 1  # flora_msgs/EpisodeEvent START / END


@dataclass(frozen=True)
class FrameOutcome:
    """What one frame produced. ``flow`` is None when the frame is outside an episode, stale, or
    its episode could not start (``error`` says why); ``started`` marks an episode's first frame
    (publish the relocated RoIs then)."""

    episode: int
    step: int
    flow: MotionFlow | None = None
    started: bool = False
    stale: bool = False
    error: str = ""


class EpisodeFlow:
    """Episode bookkeeping around one :class:`FlowGenerator` (see the module docstring)."""

    def __init__(self, generator: FlowGenerator, implicit_start: bool = True) -> None:
        self.generator = generator
        self.implicit_start = implicit_start  # start episode 0 on the first frame if no event came
        self._pending: tuple[int, int] | None = None  # (episode, stamp) of a START not yet begun
        self._end_ns: int | None = None
        self._episode: int | None = None
        self._active = False
        self._seen_event = False

    @property
    def episode(self) -> int | None:
        return self._episode

    def on_event(self, event: int, episode: int, stamp_ns: int) -> None:
        """An EpisodeEvent (START or END) with its header stamp."""
        self._seen_event = True
        if int(event) == EPISODE_START:
            self._pending, self._end_ns, self._active = (int(episode), int(stamp_ns)), None, False
        elif int(event) == EPISODE_END:
            self._end_ns = int(stamp_ns)
        else:
            raise ValueError(f"EpisodeEvent.event must be START ({EPISODE_START}) or END ({EPISODE_END}), got {event}")

    def on_frame(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Any, stamp_ns: int) -> FrameOutcome | None:
        """Process one aligned frame; None when it belongs to no episode."""
        stamp_ns = int(stamp_ns)
        if self._end_ns is not None and stamp_ns > self._end_ns:
            self._active = False
        starting = self._pending is not None and stamp_ns >= self._pending[1]
        if not starting and self.implicit_start and not self._seen_event and self._episode is None:
            starting, self._pending = True, (0, stamp_ns)
        if starting:
            self._episode = self._pending[0]
            self._pending = None
            try:
                flow = self.generator.start(rgb, depth, intrinsics, stamp_ns)
            except (RelocationError, CanonicalFrameError, FlowError, ValueError) as exc:
                self._active = False
                return FrameOutcome(self._episode, 0, error=f"{type(exc).__name__}: {exc}")
            self._active = True
            return FrameOutcome(self._episode, 0, flow=flow, started=True)
        if not self._active:
            return None
        try:
            flow = self.generator.step(rgb, depth, stamp_ns)
        except StaleFrameError as exc:
            return FrameOutcome(self._episode, self.generator.step_index, stale=True, error=str(exc))
        return FrameOutcome(self._episode, self.generator.step_index, flow=flow)
