"""Test-wide settings: ROS stays on loopback, each ROS test gets its own domain, MuJoCo renders headless."""

from __future__ import annotations

import itertools
import os

import pytest

from launch_scripts.environment import FASTDDS_PROFILE, private_domain_id, ros_environment

# Set before anything imports rclpy or mujoco, for this process and every child it starts.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)

_domains = itertools.count(private_domain_id())


@pytest.fixture
def ros_env() -> dict:
    """Environment for the ROS processes of one test: loopback only, a domain no other test uses."""
    domain = private_domain_id(next(_domains))
    return ros_environment(domain)
