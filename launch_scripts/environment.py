"""The environment every FLORA-ROS process runs with.

DDS discovery must stay on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): this machine's
loopback has no multicast, so Fast DDS would otherwise announce itself on the network interface.
A private ``ROS_DOMAIN_ID`` keeps concurrent graphs (tests, benchmarks) apart, and the Fast DDS
profile enlarges the shared-memory segment so camera frames are not dropped.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

FASTDDS_PROFILE = Path(__file__).resolve().parent / "fastdds_loopback.xml"
# Domain IDs 1..100 are safe on Linux with the default port mapping; 0 is everyone's default.
MIN_PRIVATE_DOMAIN = 1
MAX_PRIVATE_DOMAIN = 100


def private_domain_id(seed: int | None = None) -> int:
    """A domain ID unlikely to collide with another graph on this machine."""
    value = os.getpid() if seed is None else seed
    return MIN_PRIVATE_DOMAIN + value % (MAX_PRIVATE_DOMAIN - MIN_PRIVATE_DOMAIN + 1)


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
