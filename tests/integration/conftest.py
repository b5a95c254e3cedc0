"""Fixtures of the integration tests: an rclpy participant of our own in the test's private domain."""

from __future__ import annotations

import pytest

from tests.integration.ros_harness import TestParticipant


@pytest.fixture
def participant(ros_env: dict):
    p = TestParticipant(int(ros_env["ROS_DOMAIN_ID"]))
    yield p
    p.close()
