"""Fast DDS shared-memory segments that dead processes left in /dev/shm, found and removed.

Every Fast DDS participant maps a segment ``/dev/shm/fastrtps_<id>`` (17.5 MB with this project's
profile) and holds an exclusive ``flock`` on its companion ``fastrtps_<id>_el`` while it lives. A
process that is killed (SIGKILL from a supervisor, a crash, a test killing a learner on purpose)
never removes its segment, and /dev/shm is memory: one day of this project's tests on a
development machine left 80 of them, about half a gigabyte. A segment whose ``_el`` nobody holds
belongs to no live process; this is the check ``fastdds shm clean`` makes, without needing the
Fast DDS tools. Files younger than ``min_age_s`` are left alone (a participant starting up
creates its files a moment before it locks them).

``python -m launch_scripts.fastdds_shm`` removes them and says how much it freed.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from launch_scripts.environment import try_exclusive_lock

__all__ = ["StaleSegments", "remove_stale_segments", "stale_segments"]

SHM_DIR = Path("/dev/shm")


@dataclass(frozen=True)
class StaleSegments:
    files: tuple[Path, ...] = ()
    bytes: int = 0

    @property
    def count(self) -> int:
        """Segments (an ``_el`` lock file and what belongs to it count once)."""
        return sum(f.name.endswith("_el") for f in self.files)


def stale_segments(shm_dir: Path = SHM_DIR, min_age_s: float = 10.0) -> StaleSegments:
    """The Fast DDS files in ``shm_dir`` that belong to no live process (module doc)."""
    files: list[Path] = []
    now = time.time()
    for lock in sorted(shm_dir.glob("fastrtps_*_el")):
        try:
            if now - lock.stat().st_mtime < min_age_s or not _unheld(lock):
                continue
        except OSError:  # gone meanwhile, or not ours to open
            continue
        base = lock.with_name(lock.name[: -len("_el")])
        files += [p for p in (base, shm_dir / f"sem.{base.name}_mutex") if p.exists()]
        files.append(lock)
    return StaleSegments(tuple(files), sum(_size(f) for f in files))


def remove_stale_segments(shm_dir: Path = SHM_DIR, min_age_s: float = 10.0) -> StaleSegments:
    """Remove what :func:`stale_segments` finds; returns what was removed."""
    removed, freed = [], 0
    for f in stale_segments(shm_dir, min_age_s).files:
        size = _size(f)
        try:
            f.unlink()
        except OSError:
            continue
        removed.append(f)
        freed += size
    return StaleSegments(tuple(removed), freed)


def _size(f: Path) -> int:
    try:
        return f.stat().st_size
    except OSError:
        return 0


def _unheld(lock: Path) -> bool:
    fd = try_exclusive_lock(lock)
    if fd is None:
        return False
    os.close(fd)
    return True


def main() -> int:
    removed = remove_stale_segments()
    print(f"removed {removed.count} stale Fast DDS shared-memory segments ({removed.bytes / 1e6:.0f} MB) "
          f"from {SHM_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
