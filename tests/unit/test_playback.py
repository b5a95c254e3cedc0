"""PlaybackClock: recorded pace, rate scaling, and pauses that leave the pace of what follows alone."""

from __future__ import annotations

import pytest

from flora.playback import PlaybackClock


class FakeTime:
    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.t += seconds


def _clock(rate: float) -> tuple[PlaybackClock, FakeTime]:
    fake = FakeTime()
    return PlaybackClock(rate, now=fake.now, sleep=fake.sleep), fake


def test_messages_go_out_at_their_recorded_offsets_scaled_by_the_rate() -> None:
    clock, fake = _clock(2.0)
    clock.wait_until(0.0)
    clock.wait_until(1.0)
    assert fake.t == pytest.approx(100.5)
    fake.t += 0.2  # publishing took a while: the next wait is shorter, not the whole period
    clock.wait_until(1.5)
    assert fake.t == pytest.approx(100.75)
    assert clock.elapsed() == pytest.approx(0.75)


def test_a_pause_does_not_make_the_frames_behind_it_overdue() -> None:
    clock, fake = _clock(1.0)
    clock.wait_until(0.0)
    with clock.paused():
        fake.t += 3.0  # an event waiting 3 s for its acknowledgement
    fake.slept.clear()
    for i in range(1, 31):  # a second of 30 Hz frames keeps its pace
        clock.wait_until(i / 30.0)
    assert len(fake.slept) == 30 and all(s == pytest.approx(1 / 30) for s in fake.slept)
    assert clock.elapsed() == pytest.approx(1.0)


def test_a_pause_that_raises_still_counts_as_paused() -> None:
    clock, fake = _clock(1.0)
    with pytest.raises(RuntimeError), clock.paused():
        fake.t += 2.0
        raise RuntimeError("boom")
    assert clock.elapsed() == pytest.approx(0.0)


def test_rate_zero_never_sleeps_and_a_negative_rate_is_refused() -> None:
    clock, fake = _clock(0.0)
    clock.wait_until(10.0)
    assert fake.slept == []
    with pytest.raises(ValueError, match="rate must be >= 0"):
        PlaybackClock(-1.0)
