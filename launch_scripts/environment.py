"""The environment every FLORA-ROS process runs with.

DDS discovery must stay on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): this machine's
loopback has no multicast, so Fast DDS would otherwise announce itself on the network interface.
A private ``ROS_DOMAIN_ID`` keeps concurrent graphs (tests, benchmarks) apart, and the Fast DDS
profile enlarges the shared-memory segment so camera frames are not dropped.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

FASTDDS_PROFILE = Path(__file__).resolve().parent / "fastdds_loopback.xml"
# Domain IDs 1..100 are safe on Linux with the default port mapping; 0 is everyone's default.
MIN_PRIVATE_DOMAIN = 1
MAX_PRIVATE_DOMAIN = 100


def private_domain_id(seed: int | None = None) -> int:
    """A domain ID unlikely to collide with another graph on this machine (not claimed: see
    :func:`claim_domain_id`)."""
    value = os.getpid() if seed is None else seed
    return MIN_PRIVATE_DOMAIN + value % (MAX_PRIVATE_DOMAIN - MIN_PRIVATE_DOMAIN + 1)


# Claims are advisory file locks, one file per domain, shared by every user of the machine; the
# kernel drops a lock when its holder exits, however it exits, so a killed run never leaks a domain.
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "flora_ros_domains"
_claimed: dict[int, int] = {}  # domain → the open lock file's descriptor, in this process


def try_exclusive_lock(path: Path, create: bool = False) -> int | None:
    """An open descriptor of ``path`` holding an exclusive ``flock`` on it (closing it releases the lock),
    or None when another open file holds one or the file cannot be opened."""
    try:
        fd = os.open(path, os.O_RDONLY | (os.O_CREAT if create else 0), 0o666)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def claim_domain_id(seed: int | None = None) -> int:
    """A private domain ID no other FLORA-ROS process on this machine holds, held until
    :func:`release_domain_id` or this process's exit.

    Tries the domains from ``private_domain_id(seed)`` on. Two pytest runs (or two ``flora demo``
    runs) on one machine otherwise pick domains from their PIDs and can share one, and then each
    graph's nodes hear the other's. Where the lock directory cannot be used, the unclaimed
    ``private_domain_id(seed)`` is returned.
    """
    first = private_domain_id(seed)
    span = MAX_PRIVATE_DOMAIN - MIN_PRIVATE_DOMAIN + 1
    try:
        if not DOMAIN_LOCK_DIR.is_dir():
            DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
            DOMAIN_LOCK_DIR.chmod(0o1777)  # every user's runs claim here, like /tmp itself
    except OSError:
        return first
    for k in range(span):
        domain = MIN_PRIVATE_DOMAIN + (first - MIN_PRIVATE_DOMAIN + k) % span
        if domain in _claimed:
            continue
        fd = try_exclusive_lock(DOMAIN_LOCK_DIR / f"{domain}.lock", create=True)
        if fd is not None:
            _claimed[domain] = fd
            return domain
    raise RuntimeError(f"all ROS domains {MIN_PRIVATE_DOMAIN}..{MAX_PRIVATE_DOMAIN} are held by other FLORA-ROS "
                       f"processes on this machine (locks in {DOMAIN_LOCK_DIR})")


def release_domain_id(domain: int) -> None:
    """Give back a domain :func:`claim_domain_id` returned (a no-op for one not claimed here)."""
    fd = _claimed.pop(domain, None)
    if fd is not None:
        os.close(fd)  # closing the descriptor drops its lock


def ros_environment(domain_id: int, base: Mapping[str, str] | None = None, loopback_profile: bool = True) -> dict:
    """A copy of ``base`` (default: this process's environment) set up for a loopback-only graph."""
    if not MIN_PRIVATE_DOMAIN <= domain_id <= 232:
        raise ValueError(f"ROS_DOMAIN_ID {domain_id} is outside 1..232")
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    if loopback_profile:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)
    return env
