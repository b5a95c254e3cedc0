"""Stale Fast DDS shared-memory segments: found by their unheld lock files, removed; live ones kept."""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from flora.robot.doctor import OK, WARN, check_shared_memory
from launch_scripts.fastdds_shm import remove_stale_segments, stale_segments


def _segment(shm: Path, name: str, size: int, age_s: float, mutex: bool = False) -> Path:
    old = time.time() - age_s
    files = [shm / name, shm / f"{name}_el"] + ([shm / f"sem.{name}_mutex"] if mutex else [])
    for f in files:
        f.write_bytes(b"\0" * (size if f.name == name else 0))
        os.utime(f, (old, old))
    return shm / f"{name}_el"


def test_only_segments_whose_lock_nobody_holds_are_removed(tmp_path: Path) -> None:
    _segment(tmp_path, "fastrtps_dead0000dead0000", 4096, age_s=600)
    _segment(tmp_path, "fastrtps_port7411", 128, age_s=600, mutex=True)
    live = _segment(tmp_path, "fastrtps_live0000live0000", 4096, age_s=600)
    _segment(tmp_path, "fastrtps_young000young000", 4096, age_s=0)  # a participant still starting up
    (tmp_path / "fastrtps_nolock0000000000").write_bytes(b"\0" * 64)  # no _el: not ours to judge
    holder = os.open(live, os.O_RDONLY)
    fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a live participant does
    try:
        found = stale_segments(tmp_path)
        assert found.count == 2 and found.bytes == 4096 + 128
        removed = remove_stale_segments(tmp_path)
        assert removed.count == 2 and removed.bytes == 4096 + 128
        assert sorted(p.name for p in tmp_path.iterdir()) == [
            "fastrtps_live0000live0000", "fastrtps_live0000live0000_el", "fastrtps_nolock0000000000",
            "fastrtps_young000young000", "fastrtps_young000young000_el"]
        assert stale_segments(tmp_path).count == 0
    finally:
        os.close(holder)
    assert stale_segments(tmp_path).count == 1  # its holder gone, the live one is stale now


def test_the_doctor_warns_about_stale_segments_and_says_how_to_free_them() -> None:
    assert check_shared_memory(0, 0).level == OK
    check = check_shared_memory(3, 52_000_000)
    assert check.level == WARN and "3 Fast DDS segments" in check.message and "52 MB" in check.message
    assert "python -m launch_scripts.fastdds_shm" in check.message
