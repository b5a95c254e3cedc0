"""RGB-D pairing by stamp: in order, any arrival order, with drops, stale stamps and gaps counted."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from flora.sync import RgbdSynchronizer, SyncConfig

MS = 1_000_000
PERIOD = 33 * MS


def feed(sync: RgbdSynchronizer, events: list[tuple[str, int]]) -> list[int]:
    out = []
    for kind, stamp in events:
        if kind == "info":
            frames = sync.add_camera_info(("info", stamp))
        elif kind == "color":
            frames = sync.add_color(stamp, ("color", stamp))
        else:
            frames = sync.add_depth(stamp, ("depth", stamp))
        for f in frames:
            assert f.color == ("color", f.stamp_ns) and f.depth[0] == "depth"
            out.append(f.stamp_ns)
    return out


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 30), st.integers(0, 2**31))
def test_every_frame_comes_out_once_in_order_when_parts_arrive_shuffled_within_a_frame(n: int, seed: int) -> None:
    rng = random.Random(seed)
    events = [("info", 0)]
    for i in range(n):
        parts = [("color", (i + 1) * PERIOD), ("depth", (i + 1) * PERIOD)]
        rng.shuffle(parts)
        events += parts
    sync = RgbdSynchronizer(SyncConfig(expected_rate_hz=1e9 / PERIOD))
    assert feed(sync, events) == [(i + 1) * PERIOD for i in range(n)]
    assert sync.stats.emitted == n and sync.stats.gap_frames == 0 and sync.stats.dropped_color == 0


def test_a_colour_frame_without_depth_is_dropped_and_counted() -> None:
    sync = RgbdSynchronizer()
    events = [("info", 0), ("color", 1 * PERIOD), ("color", 2 * PERIOD), ("depth", 2 * PERIOD)]
    assert feed(sync, events) == [2 * PERIOD]
    assert sync.stats.dropped_color == 1


def test_stale_and_out_of_order_stamps_are_refused() -> None:
    sync = RgbdSynchronizer()
    assert feed(sync, [("info", 0), ("color", 5 * PERIOD), ("depth", 5 * PERIOD)]) == [5 * PERIOD]
    assert feed(sync, [("color", 4 * PERIOD), ("depth", 4 * PERIOD), ("color", 5 * PERIOD)]) == []
    assert sync.stats.stale == 3


def test_gaps_in_the_stamp_sequence_are_counted() -> None:
    sync = RgbdSynchronizer(SyncConfig(expected_rate_hz=1e9 / PERIOD))
    events = [("info", 0)] + [(k, i * PERIOD) for i in (1, 2, 5, 6) for k in ("color", "depth")]
    assert feed(sync, events) == [PERIOD, 2 * PERIOD, 5 * PERIOD, 6 * PERIOD]
    assert sync.stats.gap_frames == 2


def test_frames_wait_for_camera_info() -> None:
    sync = RgbdSynchronizer()
    assert feed(sync, [("color", PERIOD), ("depth", PERIOD)]) == []
    assert sync.stats.missing_info >= 1
    assert feed(sync, [("info", 0)]) == [PERIOD]


def test_slop_pairs_nearby_stamps() -> None:
    sync = RgbdSynchronizer(SyncConfig(slop_ns=2 * MS))
    assert feed(sync, [("info", 0), ("color", PERIOD), ("depth", PERIOD + MS)]) == [PERIOD]
    assert feed(sync, [("color", 2 * PERIOD), ("depth", 2 * PERIOD + 5 * MS)]) == []


def test_pending_queues_are_bounded() -> None:
    sync = RgbdSynchronizer(SyncConfig(max_pending=5))
    feed(sync, [("info", 0)] + [("color", i * PERIOD) for i in range(1, 21)])
    assert sync.stats.dropped_color == 15


def test_a_stamp_far_in_the_past_starts_a_new_stream_instead_of_stalling_it() -> None:
    sync = RgbdSynchronizer(SyncConfig(rewind_s=1.0))
    first = [("info", 0)] + [(k, 100 * PERIOD + i * PERIOD) for i in range(3) for k in ("color", "depth")]
    assert feed(sync, first) == [100 * PERIOD + i * PERIOD for i in range(3)]
    assert feed(sync, [("color", 101 * PERIOD), ("depth", 101 * PERIOD)]) == []  # slightly older: stale
    again = [(k, i * PERIOD) for i in range(3) for k in ("color", "depth")]  # the bag played again
    assert feed(sync, again) == [0, PERIOD, 2 * PERIOD]
    assert (sync.stats.stale, sync.stats.rewinds, sync.stats.emitted) == (2, 1, 6)
