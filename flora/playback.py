"""The clock a bag replay is paced by: recorded time, scaled by a rate, with pauses that do not count.

A player publishes each message when the wall clock, since playback began and less the time it
spent paused, reaches the message's recorded offset divided by ``rate``. Pausing matters: a player
that waits for a reader to acknowledge an event and then goes on by the unpaused clock finds every
message of the wait overdue and sends them in one burst, which overruns the subscribers' queues.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["PlaybackClock"]


class PlaybackClock:
    """``rate`` > 0: recorded seconds per wall second; 0: no pacing (as fast as possible)."""

    def __init__(self, rate: float, now: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if rate < 0:
            raise ValueError(f"rate must be >= 0, got {rate!r}")
        self.rate = float(rate)
        self._now, self._sleep = now, sleep
        self._start = now()

    def wait_until(self, bag_s: float) -> None:
        """Sleep until the message ``bag_s`` recorded seconds into the bag is due (at once when late)."""
        if self.rate > 0:
            delay = self._start + bag_s / self.rate - self._now()
            if delay > 0:
                self._sleep(delay)

    @contextmanager
    def paused(self) -> Iterator[None]:
        """The time spent inside does not count as playback time."""
        began = self._now()
        try:
            yield
        finally:
            self._start += self._now() - began

    def elapsed(self) -> float:
        """Wall seconds of playback so far, pauses left out."""
        return self._now() - self._start
