"""Pairing colour, depth and camera info into RGB-D frames by stamp, and counting what went missing.

A RealSense driver publishes colour, aligned depth and camera_info as separate topics whose stamps
match for one frame; a bag replays them the same way. :class:`RgbdSynchronizer` collects them and
emits complete frames in stamp order, and keeps the books a robot-learning engineer needs:
frames dropped because a part never arrived, stale stamps (older than a frame already emitted),
and gaps in the stamp sequence larger than the expected period (frames the camera or the network
lost). A stamp far older than the last frame (``rewind_s``) is not stale but a new stream — a bag
played again, a camera driver restarted on another clock — and starts the pairing afresh (counted
as a rewind), instead of rejecting every frame from then on. The ``camera`` node and offline tools
share it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SyncConfig:
    """How colour and depth are paired."""

    slop_ns: int = 0
    """Largest stamp difference between colour and depth of one frame (0: stamps must match exactly)."""
    max_pending: int = 30
    """Unpaired messages kept per stream; older ones are dropped and counted."""
    expected_rate_hz: float = 0.0
    """Camera rate, for counting gaps in the stamp sequence (0: do not count gaps)."""
    rewind_s: float = 2.0
    """A stamp this much older than the last frame starts a new stream instead of counting as stale (0: never)."""


@dataclass(frozen=True)
class RgbdParts:
    stamp_ns: int
    color: Any
    depth: Any
    camera_info: Any


@dataclass
class SyncStats:
    emitted: int = 0
    dropped_color: int = 0  # colour frames whose depth never came
    dropped_depth: int = 0  # depth frames whose colour never came
    stale: int = 0  # messages stamped at or before the last emitted frame
    missing_info: int = 0  # paired frames held back because no camera_info had arrived yet
    gap_frames: int = 0  # frames missing from the stamp sequence at the expected rate
    rewinds: int = 0  # times the stamps jumped back by more than rewind_s (a new stream)
    last_stamp_ns: int | None = None


class RgbdSynchronizer:
    def __init__(self, config: SyncConfig | None = None) -> None:
        self.config = config or SyncConfig()
        self.stats = SyncStats()
        self._colors: dict[int, Any] = {}
        self._depths: dict[int, Any] = {}
        self._info: Any = None

    def add_camera_info(self, msg: Any) -> list[RgbdParts]:
        """Intrinsics rarely change: the latest camera_info serves every frame after it."""
        self._info = msg
        return self._match()

    def add_color(self, stamp_ns: int, msg: Any) -> list[RgbdParts]:
        return self._add(self._colors, stamp_ns, msg)

    def add_depth(self, stamp_ns: int, msg: Any) -> list[RgbdParts]:
        return self._add(self._depths, stamp_ns, msg)

    def _add(self, pending: dict[int, Any], stamp_ns: int, msg: Any) -> list[RgbdParts]:
        last = self.stats.last_stamp_ns
        rewind_ns = self.config.rewind_s * 1e9
        if last is not None and rewind_ns > 0 and stamp_ns < last - rewind_ns:
            self.stats.rewinds += 1  # a new stream: what was pending belongs to the old one
            self.stats.last_stamp_ns = last = None
            self._colors.clear()
            self._depths.clear()
        if last is not None and stamp_ns <= last:
            self.stats.stale += 1
            return []
        pending[stamp_ns] = msg
        return self._match()

    def _match(self) -> list[RgbdParts]:
        out: list[RgbdParts] = []
        slop = self.config.slop_ns
        for color_stamp in sorted(self._colors):
            depth_stamp = self._partner(color_stamp, slop)
            if depth_stamp is None:
                continue
            if self._info is None:
                self.stats.missing_info += 1
                break  # keep them until intrinsics arrive
            color = self._colors.pop(color_stamp)
            depth = self._depths.pop(depth_stamp)
            # Anything older than this frame can no longer be paired in order: drop and count it.
            for stamp in [s for s in self._colors if s < color_stamp]:
                del self._colors[stamp]
                self.stats.dropped_color += 1
            for stamp in [s for s in self._depths if s < depth_stamp]:
                del self._depths[stamp]
                self.stats.dropped_depth += 1
            self._count_gap(color_stamp)
            self.stats.last_stamp_ns = color_stamp
            self.stats.emitted += 1
            out.append(RgbdParts(color_stamp, color, depth, self._info))
        self._trim(self._colors, "dropped_color")
        self._trim(self._depths, "dropped_depth")
        return out

    def _partner(self, color_stamp: int, slop: int) -> int | None:
        if color_stamp in self._depths:
            return color_stamp
        if slop <= 0 or not self._depths:
            return None
        best = min(self._depths, key=lambda s: abs(s - color_stamp))
        return best if abs(best - color_stamp) <= slop else None

    def _count_gap(self, stamp: int) -> None:
        last, rate = self.stats.last_stamp_ns, self.config.expected_rate_hz
        if last is None or rate <= 0:
            return
        period = 1e9 / rate
        missed = round((stamp - last) / period) - 1
        if missed > 0:
            self.stats.gap_frames += missed

    def _trim(self, pending: dict[int, Any], counter: str) -> None:
        while len(pending) > self.config.max_pending:
            del pending[min(pending)]
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
