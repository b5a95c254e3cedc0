"""``flora roi from-sim`` and ``flora flow extract`` end to end on a short simulated episode.

The bag is written here from sim frames with BagWriter (RealSense topic names, 16UC1 depth as a
RealSense sends it, episode events, one frame out of order), so the test does not depend on how
the sim recorder lays out its bags.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.bags import BagReader, BagWriter
from flora.cli import main
from flora.flow.replay import CAMERA_INFO_TOPIC, COLOR_TOPIC, DEPTH_TOPIC, EPISODE_TOPIC, FLOW_TOPIC, ROIS_TOPIC
from flora.flow.roi import RoiSpec
from flora_msgs_py import convert, sensors
from flora_msgs_py.convert import motion_flow_from_msg

SIZE = 128
STEPS = 12
STEP_NS = 100_000_000
FRAME = "camera_color_optical_frame"


def _write_bag(path: Path, spec: RoiSpec) -> int:
    """One scripted box_open episode (seed 1) as a bag; returns the number of frames in order."""
    from flora.sim import make_env
    from flora.sim.scripted import make_policy

    env = make_env("box_open", "default", SIZE)
    try:
        policy = make_policy("scripted", env, seed=1)
        obs, info = env.reset(seed=1)
        start = 1_000_000_000
        with BagWriter(path) as bag:
            bag.write(
                EPISODE_TOPIC,
                "flora_msgs/msg/EpisodeEvent",
                convert.episode_event_fields(convert.EPISODE_START, 3, start, task="box_open"),
                start,
            )
            for step in range(STEPS + 1):
                stamp = start + step * STEP_NS
                if step == 5:  # a late frame: its stamp goes backwards
                    stamp = start + 2 * STEP_NS + 1
                bag.write(
                    COLOR_TOPIC, "sensor_msgs/msg/Image", sensors.rgb_image_fields(obs["rgb"], stamp, FRAME), stamp
                )
                bag.write(
                    DEPTH_TOPIC,
                    "sensor_msgs/msg/Image",
                    sensors.depth_image_fields(obs["depth"], stamp, FRAME, encoding="16UC1"),
                    stamp,
                )
                bag.write(
                    CAMERA_INFO_TOPIC,
                    "sensor_msgs/msg/CameraInfo",
                    sensors.camera_info_fields(env.camera_intrinsics(), stamp, FRAME),
                    stamp,
                )
                obs, _, _, _, info = env.step(policy.act(obs, info))
            end = start + STEPS * STEP_NS
            bag.write(
                EPISODE_TOPIC,
                "flora_msgs/msg/EpisodeEvent",
                convert.episode_event_fields(convert.EPISODE_END, 3, end, task="box_open"),
                end,
            )
    finally:
        env.close()
    return STEPS  # frames 0..STEPS, one of them stale


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("roi") / "box_open.roi.yaml"
    assert main(["roi", "from-sim", "--task", "box_open", "--out", str(out), "--image-size", str(SIZE)]) == 0
    return out


def test_roi_from_sim_writes_a_loadable_spec(spec_file: Path) -> None:
    spec = RoiSpec.load(spec_file)
    assert spec.task == "box_open" and spec.names == ("gripper", "handle", "box")
    assert spec.image_size == (SIZE, SIZE) and spec.reference_depth is not None
    assert spec.reference_labels is not None and set(np.unique(spec.reference_labels)) == {0, 1, 2, 3}
    assert spec.frame.origin.roi == "box" and spec.moves_with == {"handle": "box"}
    assert spec.fixed == ()  # the box's lid opens: not a fixed RoI


def test_flow_extract_replays_a_bag_into_flow_states(
    spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "episode.mcap"
    in_order = _write_bag(bag, RoiSpec.load(spec_file))
    out = tmp_path / "flow.mcap"
    assert (
        main(
            [
                "flow",
                "extract",
                "--bag",
                str(bag),
                "--roi-spec",
                str(spec_file),
                "--out",
                str(out),
                "--points-per-roi",
                "16",
            ]
        )
        == 0
    )
    assert "1 out-of-order frames skipped" in capsys.readouterr().out
    reader = BagReader(out)
    flows = list(reader.messages([FLOW_TOPIC]))
    rois = list(reader.messages([ROIS_TOPIC]))
    assert len(flows) == in_order and len(rois) == 1
    assert [m.msg.episode for m in flows] == [3] * in_order
    assert [m.msg.step for m in flows] == list(range(in_order))
    stamps = [m.stamp_ns for m in flows]
    assert stamps == sorted(stamps) and stamps[0] == 1_000_000_000
    flow = motion_flow_from_msg(flows[-1].msg)
    # 16 tracked points per RoI, and the gripper's tool point (flora.flow.tool_point) after its own.
    assert flow.names == ("gripper", "handle", "box") and list(flow.counts) == [17, 16, 16]
    assert flow.canonical_frame_id == "canonical_box" == flows[-1].msg.header.frame_id
    assert np.isfinite(flow.points).all() and flow.visible.mean() > 0.7
    assert list(rois[0].msg.names) == ["gripper", "handle", "box"] and min(rois[0].msg.scores) > 0.25


def test_flow_extract_reports_a_reference_that_does_not_match(
    spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "blank.mcap"
    rng = np.random.default_rng(0)
    with BagWriter(bag) as writer:
        for step in range(3):
            stamp = (step + 1) * STEP_NS
            rgb = rng.integers(0, 255, size=(SIZE, SIZE, 3), dtype=np.uint8)
            depth = np.full((SIZE, SIZE), 1.0, np.float32)
            depth[40:80, 40:80] = 0.9  # something above the table, but not the box
            writer.write(COLOR_TOPIC, "sensor_msgs/msg/Image", sensors.rgb_image_fields(rgb, stamp, FRAME), stamp)
            writer.write(DEPTH_TOPIC, "sensor_msgs/msg/Image", sensors.depth_image_fields(depth, stamp, FRAME), stamp)
            k = {"fx": 150.0, "fy": 150.0, "cx": 63.5, "cy": 63.5, "width": SIZE, "height": SIZE}
            writer.write(
                CAMERA_INFO_TOPIC,
                "sensor_msgs/msg/CameraInfo",
                sensors.camera_info_fields(type("K", (), k)(), stamp, FRAME),
                stamp,
            )
    out = tmp_path / "flow.mcap"
    assert main(["flow", "extract", "--bag", str(bag), "--roi-spec", str(spec_file), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "NO FLOW" in err and "RelocationError" in err and "score" in err
    assert list(BagReader(out).messages([FLOW_TOPIC])) == []


def test_roi_make_writes_the_boxes_links_and_fixed_rois_a_person_gives(tmp_path: Path) -> None:
    import cv2

    image = tmp_path / "ref.png"
    assert cv2.imwrite(str(image), np.full((48, 64, 3), 128, np.uint8))
    out = tmp_path / "peg.roi.yaml"
    assert main(["roi", "make", "--image", str(image), "--task", "peg", "--out", str(out),
                 "--box", "gripper=1,1,20,12", "--box", "peg=30,20,8,16", "--box", "fixture=40,30,20,12",
                 "--origin", "fixture", "--x-toward", "peg", "--fixed", "fixture"]) == 0
    spec = RoiSpec.load(out)
    assert spec.names == ("gripper", "peg", "fixture") and spec.fixed == ("fixture",) and spec.task == "peg"
    assert main(["roi", "make", "--image", str(image), "--out", str(out), "--box", "peg=30,20,8,16",
                 "--origin", "peg", "--x-toward", "peg", "--fixed", "hole"]) == 2  # no such RoI: refused
