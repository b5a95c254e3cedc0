"""Two real rclpy processes exchange a flora_msgs/FlowState over DDS on loopback, in a private domain."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

PEERS = Path(__file__).parent / "peers"
sys.path.insert(0, str(PEERS))
from flow_publisher import known_flow  # noqa: E402


def test_flow_state_crosses_processes(ros_env: dict) -> None:
    assert ros_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    listener = subprocess.Popen(
        [sys.executable, str(PEERS / "flow_listener.py")], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    publisher = subprocess.Popen(
        [sys.executable, str(PEERS / "flow_publisher.py")], env=ros_env, stderr=subprocess.PIPE
    )
    try:
        out, err = listener.communicate(timeout=40)
        publisher.wait(timeout=40)
    finally:
        for proc in (listener, publisher):
            if proc.poll() is None:
                proc.kill()
    assert listener.returncode == 0, err.decode()
    received = json.loads(out)
    sent = known_flow()
    assert received["stamp_ns"] == 1_234_567_890
    assert (received["frame_id"], received["episode"], received["step"]) == ("camera", 3, 42)
    assert received["names"] == list(sent.names)
    assert received["counts"] == sent.counts.tolist()
    np.testing.assert_allclose(received["points"], sent.points, rtol=1e-6, atol=1e-6)  # float32 on the wire
    assert received["visible"] == sent.visible.tolist()
    assert publisher.returncode == 0, publisher.stderr.read().decode() if publisher.stderr else ""
