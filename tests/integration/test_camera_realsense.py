"""The camera node on RealSense-format bags replayed by bag_player, as real processes: colour bgr8 or rgb8,
aligned depth 16UC1 millimetres or 32FC1 metres, camera_info — out come RgbdFrames in rgb8 and metric depth
with the intrinsics, and the frames that lost a part or came with a stale stamp are counted on /diagnostics."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flora.bags import BagWriter
from flora_msgs_py import convert, sensors
from tests.integration.ros_harness import launch

pytestmark = pytest.mark.slow
RATE_HZ = 30.0
PERIOD_NS = round(1e9 / RATE_HZ)
BASE_NS = 5_000_000_000
W, H = 64, 48
INTRINSICS = SimpleNamespace(width=W, height=H, fx=61.5, fy=62.5, cx=31.5, cy=23.5)
TOPICS = {"color": "/camera/camera/color/image_raw", "depth": "/camera/camera/aligned_depth_to_color/image_raw",
          "info": "/camera/camera/color/camera_info"}
COLOR_ONLY, DEPTH_ONLY, MISSING = 3, 6, 9  # frame 3 lost its depth, frame 6 its colour, frame 9 never came
FRAMES = 11
STALE = 2  # after frame 8, frame 2's colour and depth arrive again (a stale stamp)


def rgb(i: int) -> np.ndarray:
    """Colour with distinct channels (a swapped R and B shows), different per frame."""
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([(4 * x + i) % 256, (5 * y + 3 * i) % 256, np.full_like(x, 200 - i)], axis=-1).astype(np.uint8)


def depth_m(i: int) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W]
    d = 0.4 + 0.01 * x + 0.002 * y + 0.001 * i
    d[0, 0] = np.nan  # a pixel without a reading
    return d


def image_fields(i: int, part: str, realsense: bool) -> dict:
    stamp = BASE_NS + i * PERIOD_NS
    frame_id = "camera_color_optical_frame"
    if part == "color":
        if not realsense:
            return sensors.rgb_image_fields(rgb(i), stamp, frame_id)
        return {**sensors.rgb_image_fields(rgb(i)[..., ::-1], stamp, frame_id), "encoding": "bgr8"}
    return sensors.depth_image_fields(depth_m(i), stamp, frame_id, "16UC1" if realsense else "32FC1")


def write_bag(path: Path, realsense: bool) -> Path:
    with BagWriter(path) as bag:
        def put(i: int, parts: tuple[str, ...]) -> None:
            stamp = BASE_NS + i * PERIOD_NS
            bag.write(TOPICS["info"], "sensor_msgs/msg/CameraInfo",
                      sensors.camera_info_fields(INTRINSICS, stamp, "camera_color_optical_frame"), stamp)
            for part in parts:
                bag.write(TOPICS[part], "sensor_msgs/msg/Image", image_fields(i, part, realsense), stamp)

        for i in range(FRAMES):
            if i != MISSING:
                put(i, ("color",) if i == COLOR_ONLY else ("depth",) if i == DEPTH_ONLY else ("color", "depth"))
            if i == 8:
                put(STALE, ("color", "depth"))
    return path


@pytest.mark.parametrize("realsense", [True, False], ids=["bgr8_16UC1", "rgb8_32FC1"])
def test_camera_node_on_replayed_bags(tmp_path: Path, ros_env: dict, participant, realsense: bool) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from flora_msgs.msg import RgbdFrame

    bag = write_bag(tmp_path / "camera.mcap", realsense)
    frames = participant.record(RgbdFrame, "/flora/rgbd")
    diagnostics = participant.record(DiagnosticArray, "/diagnostics")
    camera = participant.watch(launch([
        {"name": "camera", "module": "flora_nodes.camera",
         "parameters": {"sync.expected_rate_hz": RATE_HZ, "report_period_s": 0.5}}], tmp_path / "logs_camera", ros_env))
    player = None
    try:
        participant.spin_until(lambda: participant.node.count_publishers("/flora/rgbd") >= 1
                               and participant.node.count_subscribers(TOPICS["color"]) >= 1, 60, "the camera node")
        participant.spin_for(0.5)  # our subscription matched on the camera's side too
        # The player's default start delay: the camera's subscriptions match the player's publishers
        # after the player sees them, and frames sent before are lost (0.3 s was too short under load).
        player = participant.watch(launch([
            {"name": "bag_player", "module": "flora_nodes.bag_player", "main": True,
             "parameters": {"bag": str(bag), "rate": 1.0, "wait_for": list(TOPICS.values())}}],
            tmp_path / "logs_player", ros_env))
        emitted = [i for i in range(FRAMES) if i not in (COLOR_ONLY, DEPTH_ONLY, MISSING)]

        def counts() -> dict[str, int]:
            if not diagnostics:
                return {}
            return {kv.key: int(kv.value) for kv in diagnostics[-1].status[0].values}

        participant.spin_until(lambda: player.finished and len(frames) >= len(emitted)
                               and counts().get("stale", 0) >= 2, 60, "the replayed frames and their statistics")
        assert camera.poll() is None
    finally:
        if player is not None:
            player.stop()
        camera.stop()
    assert [convert.stamp_ns_of(f) for f in frames] == [BASE_NS + i * PERIOD_NS for i in emitted]
    for i, f in zip(emitted, frames, strict=True):
        assert (f.color.encoding, f.depth.encoding) == ("rgb8", "32FC1")
        np.testing.assert_array_equal(sensors.image_from_msg(f.color), rgb(i))  # colour as RGB, whatever came
        got = sensors.image_from_msg(f.depth)
        assert np.isnan(got[0, 0])  # no reading stays no reading
        np.testing.assert_allclose(got[1:, 1:], depth_m(i)[1:, 1:], atol=0.5e-3 if realsense else 1e-6)  # metres
        k = sensors.intrinsics_from_camera_info(f.camera_info)
        assert k == {"fx": 61.5, "fy": 62.5, "cx": 31.5, "cy": 23.5, "width": W, "height": H}
    n = counts()
    assert n["forwarded"] == len(emitted) and n["rejected"] == 0
    assert (n["dropped_color"], n["dropped_depth"], n["stale"]) == (1, 1, 2)
    assert n["gap_frames"] == 3  # frames 3, 6 and 9 are missing from the stamp sequence at 30 Hz
    assert diagnostics[-1].status[0].level == b"\x01"  # WARN: frames were lost
