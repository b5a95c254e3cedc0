"""MCAP bags: round trip, metadata, crash safety (a killed writer leaves a readable file), bad files."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flora.bags import BagError, BagReader, BagWriter
from flora.flow import MotionFlow
from flora_msgs_py import convert

STEP_NS = 100_000_000


def write_episode(path: Path, steps: int = 20, chunk_size: int = 256 * 1024) -> list[MotionFlow]:
    rng = np.random.default_rng(1)
    flows = []
    with BagWriter(path, chunk_size=chunk_size, metadata={"episode": {"task": "box_open", "seed": 4}}) as bag:
        for step in range(steps):
            flow = MotionFlow.from_groups({"gripper": rng.normal(size=(8, 3)), "object": rng.normal(size=(5, 3))})
            flows.append(flow)
            bag.write("/flora/flow", "flora_msgs/msg/FlowState",
                      convert.flow_state_fields(flow, step * STEP_NS, 0, step), step * STEP_NS)
            image = rng.integers(0, 255, size=(16, 16, 3), dtype=np.uint8)
            bag.write("/camera/camera/color/image_raw", "sensor_msgs/msg/Image", {
                "header": convert.header_fields(step * STEP_NS, "camera_color_optical_frame"),
                "height": 16, "width": 16, "encoding": "rgb8", "step": 48, "data": image.tobytes(),
            }, step * STEP_NS)
    return flows


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "episode.mcap"
    flows = write_episode(path)
    reader = BagReader(path, strict=True)
    assert reader.topics() == {
        "/flora/flow": "flora_msgs/msg/FlowState",
        "/camera/camera/color/image_raw": "sensor_msgs/msg/Image",
    }
    assert reader.metadata() == {"episode": {"task": "box_open", "seed": "4"}}
    read = [m for m in reader.messages(["/flora/flow"])]
    assert [m.stamp_ns for m in read] == [i * STEP_NS for i in range(len(flows))]
    for message, flow in zip(read, flows, strict=True):
        got = convert.motion_flow_from_msg(message.msg)
        assert got.names == flow.names
        np.testing.assert_allclose(got.points, flow.points, rtol=1e-6, atol=1e-6)
    images = list(reader.messages(["/camera/camera/color/image_raw"]))
    assert len(images) == len(flows) and images[0].msg.encoding == "rgb8" and len(images[0].msg.data) == 16 * 16 * 3
    assert not reader.truncated


def test_writer_rejects_a_second_type_on_a_topic(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b.mcap") as bag:
        bag.write("/x", "flora_msgs/msg/PotentialState", convert.potential_state_fields(0.1, 0, 0, 0, 0), 0)
        with pytest.raises(BagError, match="/x is flora_msgs/msg/PotentialState"):
            bag.write("/x", "flora_msgs/msg/Action", convert.action_fields([0, 0, 0], 0.0, 0, 0, 0), 1)


def test_truncated_bag_reads_up_to_the_cut(tmp_path: Path) -> None:
    path = tmp_path / "episode.mcap"
    write_episode(path, steps=200, chunk_size=8 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    reader = BagReader(cut)
    got = list(reader.messages(["/flora/flow"]))
    assert 0 < len(got) < 200
    assert reader.truncated
    assert [m.stamp_ns for m in got] == [i * STEP_NS for i in range(len(got))]  # nothing garbled
    with pytest.raises(BagError, match=r"cut\.mcap: truncated"):
        list(BagReader(cut, strict=True).messages())


WRITER_THAT_DIES = """
import sys, time, numpy as np
from flora.bags import BagWriter
from flora_msgs_py import convert
bag = BagWriter(sys.argv[1], chunk_size=4096)
for step in range(10**6):
    bag.write("/flora/potential", "flora_msgs/msg/PotentialState",
              convert.potential_state_fields(step * 1e-3, 0, step, 0, step), step)
    if step == 2000:
        print("written", flush=True)
    if step > 2000:
        time.sleep(0.001)
"""


def test_killed_writer_leaves_a_readable_bag(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER_THAT_DIES, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    reader = BagReader(path)
    steps = [m.msg.step for m in reader.messages()]
    assert reader.truncated
    assert len(steps) >= 1000 and steps == list(range(len(steps)))


@pytest.mark.parametrize("content", [b"", b"not a bag at all", b"\x89MCAP0\r\n" + b"\xff" * 64])
def test_bad_files_raise_naming_the_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(BagError, match=r"bad\.mcap"):
        list(BagReader(path, strict=True).messages())


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no such bag file"):
        BagReader(tmp_path / "nope.mcap")
