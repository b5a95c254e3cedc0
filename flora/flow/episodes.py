"""Frames to episodes: which camera frame starts, continues or falls outside an episode.

:class:`EpisodeFlow` is the one place that reads ``flora_msgs/EpisodeEvent`` semantics for the
flow: an episode starts with the first frame stamped at or after its START event, and its last
frame is the one stamped at its END event. It drives a :class:`FlowGenerator` accordingly; the
tracker node feeds it live messages, ``flora flow extract`` feeds it a bag, and both publish
what it returns. Without any event (a plain camera bag), the first frame starts episode 0.

Relocation can run in another process: :class:`EpisodeRelocation` (the ``roi`` node's core)
applies the same START rule and ``FlowGenerator.relocate``; a tracker passes the RoIs it receives
to :meth:`EpisodeFlow.on_frame` (``rois=``), holding the episode's first frame until they arrive
(:meth:`EpisodeFlow.starting_episode`), or skips the episode when relocation failed
(:meth:`EpisodeFlow.fail_start`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flora.flow.canonical import CanonicalFrameError
from flora.flow.generator import FlowError, FlowGenerator, StaleFrameError
from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import RelocationError, RoiLocation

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


def starts_episode(pending: tuple[int, int] | None, stamp_ns: int) -> bool:
    """The START rule: a frame begins the pending (episode, START stamp) when stamped at or after it."""
    return pending is not None and int(stamp_ns) >= pending[1]


@dataclass(frozen=True)
class RelocationOutcome:
    """The RoIs of one episode, relocated on its first frame (``stamp_ns``), or why they were not."""

    episode: int
    stamp_ns: int
    rois: dict[str, RoiLocation] | None = None
    error: str = ""


class EpisodeRelocation:
    """The ``roi`` node's core: relocate the RoIs on the first frame of each episode (the START rule
    of :class:`EpisodeFlow`, so a tracker fed the same frames starts on the same frame)."""

    def __init__(self, generator: FlowGenerator) -> None:
        self.generator = generator  # only its relocation is used: the same table fit and relocator
        self._pending: tuple[int, int] | None = None

    def on_event(self, event: int, episode: int, stamp_ns: int) -> None:
        if int(event) == EPISODE_START:
            self._pending = (int(episode), int(stamp_ns))
        elif int(event) != EPISODE_END:
            raise ValueError(f"EpisodeEvent.event must be START ({EPISODE_START}) or END ({EPISODE_END}), got {event}")

    def starting_episode(self, stamp_ns: int) -> int | None:
        """The episode a frame with this stamp would start (None: the frame is not needed at all)."""
        return self._pending[0] if starts_episode(self._pending, stamp_ns) else None  # type: ignore[index]

    def on_frame(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Any, stamp_ns: int) -> RelocationOutcome | None:
        """Relocate when this frame starts an episode; None otherwise."""
        if not starts_episode(self._pending, stamp_ns):
            return None
        episode = self._pending[0]  # type: ignore[index]
        self._pending = None
        try:
            rois = self.generator.relocate(rgb, depth, intrinsics)
        except (RelocationError, CanonicalFrameError, FlowError, ValueError) as exc:
            return RelocationOutcome(episode, int(stamp_ns), error=f"{type(exc).__name__}: {exc}")
        return RelocationOutcome(episode, int(stamp_ns), rois=rois)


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

    def starting_episode(self, stamp_ns: int) -> int | None:
        """The episode a frame with this stamp would start, or None (changes nothing): a caller that
        gets its RoIs from elsewhere holds such a frame until they arrive."""
        if starts_episode(self._pending, stamp_ns):
            return self._pending[0]  # type: ignore[index]
        if self.implicit_start and not self._seen_event and self._episode is None:
            return 0
        return None

    def fail_start(self, stamp_ns: int, reason: str) -> FrameOutcome:
        """The frame that would start the pending episode cannot (its RoIs were not found elsewhere):
        the episode is skipped like one whose relocation failed here."""
        episode = self.starting_episode(stamp_ns)
        if episode is None:
            raise ValueError(f"frame {stamp_ns} starts no episode")
        self._episode, self._pending, self._active = episode, None, False
        return FrameOutcome(episode, 0, error=reason)

    def on_frame(self, rgb: np.ndarray, depth: np.ndarray, intrinsics: Any, stamp_ns: int,
                 rois: Mapping[str, RoiLocation] | None = None) -> FrameOutcome | None:
        """Process one aligned frame; None when it belongs to no episode. ``rois``: the RoIs
        relocated on this frame elsewhere, used when it starts an episode (see ``FlowGenerator.start``)."""
        stamp_ns = int(stamp_ns)
        if self._end_ns is not None and stamp_ns > self._end_ns:
            self._active = False
        starting = starts_episode(self._pending, stamp_ns)
        if not starting and self.implicit_start and not self._seen_event and self._episode is None:
            starting, self._pending = True, (0, stamp_ns)
        if starting:
            self._episode = self._pending[0]
            self._pending = None
            try:
                flow = self.generator.start(rgb, depth, intrinsics, stamp_ns, rois=rois)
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
