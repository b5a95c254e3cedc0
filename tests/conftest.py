"""Test-wide settings: ROS stays on loopback, each ROS test gets its own domain, MuJoCo renders headless."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import pytest

from launch_scripts.environment import (
    FASTDDS_PROFILE,
    claim_domain_id,
    private_domain_id,
    release_domain_id,
    ros_environment,
)

# Set before anything imports rclpy or mujoco, for this process and every child it starts.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)

_domains = itertools.count(private_domain_id())


@pytest.fixture
def ros_env() -> Iterator[dict]:
    """Environment for the ROS processes of one test: loopback only, a domain no other test (of this
    run or of another run on this machine) uses meanwhile."""
    domain = claim_domain_id(next(_domains))
    yield ros_environment(domain)
    release_domain_id(domain)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Nodes the tests killed on purpose leave their Fast DDS segments in /dev/shm, which is memory."""
    from launch_scripts.fastdds_shm import remove_stale_segments

    remove_stale_segments()
