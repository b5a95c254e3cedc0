"""flora_msgs serialized by rclpy decode with mcap-ros2-support (from our schema text), and back.

This proves bags written by plain Python (``mcap_ros2`` + ``flora_msgs_py.schemas``) and bags
recorded from live rclpy topics are the same bytes to every reader.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer
from rclpy.serialization import deserialize_message, serialize_message

from flora.flow import MotionFlow
from flora_msgs_py import FLORA_MSG_TYPES, convert, schemas, sensors

STAMP = 1_700_000_123_456_789


def example_fields() -> dict[str, dict]:
    rng = np.random.default_rng(0)
    flow = MotionFlow.from_groups(
        {"gripper": rng.normal(size=(5, 3)), "object": rng.normal(size=(4, 3)), "target": rng.normal(size=(2, 3))},
        visible={"gripper": [1, 1, 0, 1, 1], "object": [1, 0, 0, 1], "target": [1, 1]},
        centres={"gripper": np.array([0.25, -0.5, 0.125]), "object": np.array([0.5, 0.75, -0.25])},
    )
    return {
        "flora_msgs/msg/FlowState": convert.flow_state_fields(flow, STAMP, 4, 17, "camera_color_optical_frame"),
        "flora_msgs/msg/RoiArray": convert.roi_array_fields(
            ["gripper", "object"], np.array([[1, 2, 30, 40], [50, 60, 7.5, 8.25]]), [0.9, 0.75], STAMP, 4, 0,
            methods=["sift", "moves_with:gripper"], masks=[np.eye(3, 4, dtype=bool), None],
        ),
        "flora_msgs/msg/PotentialState": convert.potential_state_fields(
            0.625, 2, STAMP, 4, 17, False, "NaN at step 17"
        ),
        "flora_msgs/msg/RewardState": convert.reward_state_fields(
            reward=1.25, env_reward=1.0, local_pbrs=-0.125, global_ms=0.375, milestone=3, potential=0.5,
            stage=2, success=True, done=True, stamp_ns=STAMP, episode=4, step=17,
        ),
        "flora_msgs/msg/EpisodeEvent": convert.episode_event_fields(
            convert.EPISODE_END, 4, STAMP, task="box_open", variant="view1", seed=-3, success=True
        ),
        "flora_msgs/msg/Action": convert.action_fields([0.01, -0.02, 0.03, 0.0, 0.0, 0.1], 1.0, STAMP, 4, 17),
        "flora_msgs/msg/SuccessSignal": convert.success_signal_fields(True, "sim", STAMP, 4, 17),
        "flora_msgs/msg/RgbdFrame": sensors.rgbd_frame_fields(
            rng.integers(0, 255, size=(3, 4, 3), dtype=np.uint8), rng.uniform(0.5, 1.0, size=(3, 4)),
            SimpleNamespace(width=4, height=3, fx=50.0, fy=50.0, cx=1.5, cy=1.0), STAMP, "cam"),
        "flora_msgs/msg/SimGroundTruth": convert.sim_ground_truth_fields(
            {"tcp": [0.4, 0.0, 0.3], "handle": [0.5, 0.1, 0.12]}, 0.25, 1, "reach", False, STAMP, 4, 17
        ),
    }


def assert_fields_equal(actual: object, expected: object, path: str = "") -> None:
    if isinstance(expected, bytes):
        assert bytes(actual) == expected, path
    elif isinstance(expected, dict):
        assert isinstance(actual, dict), path
        assert actual.keys() == expected.keys(), path
        for key in expected:
            assert_fields_equal(actual[key], expected[key], f"{path}.{key}")
    elif isinstance(expected, list | tuple):
        actual = list(actual)
        assert len(actual) == len(expected), path
        for i, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_fields_equal(a, e, f"{path}[{i}]")
    elif isinstance(expected, float) and math.isnan(expected):
        assert math.isnan(float(actual)), (path, actual, expected)
    elif isinstance(expected, float):
        assert math.isclose(float(actual), expected, rel_tol=1e-6, abs_tol=1e-7), (path, actual, expected)
    else:
        assert actual == expected, (path, actual, expected)


def normalized(fields: dict) -> dict:
    """uint8[] arrives as bytes from both readers; compare as lists of ints."""
    out = convert.fields_of(fields) if not isinstance(fields, dict) else dict(fields)
    for key, value in out.items():
        if isinstance(value, bytes | bytearray):
            out[key] = list(value)
        elif isinstance(value, dict):
            out[key] = normalized(value)
    return out


def test_every_flora_type_is_covered() -> None:
    assert set(example_fields()) == set(FLORA_MSG_TYPES)


@pytest.mark.parametrize("type_name", FLORA_MSG_TYPES)
def test_rclpy_bytes_decode_with_mcap_ros2_and_back(type_name: str) -> None:
    fields = example_fields()[type_name]
    ros_msg = convert.to_ros(type_name, fields)
    rclpy_bytes = serialize_message(ros_msg)

    decoded = generate_dynamic(type_name, schemas.schema_text(type_name))[type_name](rclpy_bytes)
    assert_fields_equal(normalized(convert.fields_of(decoded)), fields)

    mcap_bytes = serialize_dynamic(type_name, schemas.schema_text(type_name))[type_name](fields)
    back = deserialize_message(mcap_bytes, type(ros_msg))
    assert_fields_equal(normalized(convert.fields_of(back)), fields)


def test_mcap_file_of_rclpy_messages_reads_back(tmp_path) -> None:
    path = tmp_path / "roundtrip.mcap"
    fields = example_fields()
    with path.open("wb") as stream:
        writer = Writer(stream)
        for type_name, value in fields.items():
            schema = writer.register_msgdef(schemas.schema_name(type_name), schemas.schema_text(type_name))
            writer.write_message(f"/flora/{type_name.rsplit('/', 1)[1]}", schema, value, log_time=STAMP)
        writer.finish()
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        seen = {}
        for schema, _channel, message, decoded in reader.iter_decoded_messages():
            ros_type = convert.ros_message_class(schema.name)
            again = deserialize_message(message.data, ros_type)  # the file's bytes are rclpy-readable
            seen[schema.name] = (normalized(convert.fields_of(decoded)), normalized(convert.fields_of(again)))
    assert set(seen) == set(fields)
    for type_name, (from_mcap, from_rclpy) in seen.items():
        assert_fields_equal(from_mcap, fields[type_name])
        assert_fields_equal(from_rclpy, fields[type_name])


def test_flow_state_converts_back_to_the_same_motion_flow() -> None:
    fields = example_fields()["flora_msgs/msg/FlowState"]
    msg = deserialize_message(serialize_message(convert.to_ros("flora_msgs/msg/FlowState", fields)),
                              convert.ros_message_class("flora_msgs/msg/FlowState"))
    flow = convert.motion_flow_from_msg(msg)
    assert flow.names == ("gripper", "object", "target")
    assert flow.counts.tolist() == [5, 4, 2]
    assert flow.roi_visible("object").tolist() == [True, False, False, True]
    np.testing.assert_allclose(flow.points.reshape(-1), fields["points"], rtol=1e-6)
    np.testing.assert_array_equal(flow.centre("object"), [0.5, 0.75, -0.25])
    assert flow.centre("target") is None  # carried as NaN: this RoI has none
    assert convert.stamp_ns_of(msg) == STAMP


def test_a_flow_state_without_centres_reads_as_a_flow_without_them() -> None:
    # What a bag recorded before FlowState had centres decodes to: no such attribute.
    fields = dict(example_fields()["flora_msgs/msg/FlowState"])
    del fields["centres"]
    msg = type("OldFlowState", (), {**fields, "header": None})()
    assert convert.motion_flow_from_msg(msg).centres is None
    fields["centres"] = [0.0] * 4
    with pytest.raises(ValueError, match="centres has 4 values for 3 RoIs"):
        convert.motion_flow_from_msg(type("BadFlowState", (), fields)())


def test_schema_text_names_missing_types() -> None:
    with pytest.raises(schemas.SchemaNotFoundError, match="no_such_pkg/msg/Nothing"):
        schemas.schema_text("no_such_pkg/msg/Nothing")


def test_sensor_messages_round_trip_through_rclpy() -> None:
    from flora_msgs_py import sensors

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 255, size=(6, 5, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 2.0, size=(6, 5)).astype(np.float32)
    depth[0, 0] = np.nan
    cases = {
        "rgb": ("sensor_msgs/msg/Image", sensors.rgb_image_fields(rgb, STAMP, "cam")),
        "32FC1": ("sensor_msgs/msg/Image", sensors.depth_image_fields(depth, STAMP, "cam")),
        "16UC1": ("sensor_msgs/msg/Image", sensors.depth_image_fields(depth, STAMP, "cam", "16UC1")),
    }
    decoded = {}
    for key, (type_name, fields) in cases.items():
        msg = convert.to_ros(type_name, fields)
        back = generate_dynamic(type_name, schemas.schema_text(type_name))[type_name](serialize_message(msg))
        decoded[key] = (sensors.image_from_msg(msg), sensors.image_from_msg(back))
    for via_rclpy, via_mcap in decoded.values():
        np.testing.assert_array_equal(via_rclpy, via_mcap)
    np.testing.assert_array_equal(decoded["rgb"][0], rgb)
    np.testing.assert_allclose(decoded["32FC1"][0], depth, equal_nan=True)
    np.testing.assert_allclose(decoded["16UC1"][0], depth, atol=0.0006, equal_nan=True)  # millimetre steps

    class K:
        width, height, fx, fy, cx, cy = 5, 6, 100.0, 101.0, 2.0, 2.5

    info = convert.to_ros("sensor_msgs/msg/CameraInfo", sensors.camera_info_fields(K, STAMP, "cam"))
    assert sensors.intrinsics_from_camera_info(info) == {"fx": 100.0, "fy": 101.0, "cx": 2.0, "cy": 2.5,
                                                          "width": 5, "height": 6}
    pose = convert.to_ros("geometry_msgs/msg/PoseStamped",
                          sensors.pose_stamped_fields([0.5, 0.1, 0.2], [0, 0, 0.6, 0.8], STAMP, "base"))
    position, quaternion = sensors.pose_from_msg(pose)
    np.testing.assert_allclose(position, [0.5, 0.1, 0.2])
    np.testing.assert_allclose(quaternion, [0, 0, 0.6, 0.8])
    joints = convert.to_ros("sensor_msgs/msg/JointState", sensors.joint_state_fields(["a", "b"], [0.1, -0.2], STAMP))
    assert list(joints.name) == ["a", "b"] and list(joints.position) == [0.1, -0.2]


def test_image_reader_rejects_bad_images() -> None:
    from types import SimpleNamespace

    from flora_msgs_py import sensors

    short = SimpleNamespace(height=4, width=4, encoding="rgb8", is_bigendian=0, step=12, data=b"\x00" * 10)
    with pytest.raises(ValueError, match="too short"):
        sensors.image_from_msg(short)
    odd = SimpleNamespace(height=1, width=1, encoding="yuv422", is_bigendian=0, step=2, data=b"\x00\x00")
    with pytest.raises(ValueError, match="unsupported image encoding 'yuv422'"):
        sensors.image_from_msg(odd)


def test_bag_writer_stores_rclpy_bytes_as_they_come(tmp_path) -> None:
    from flora.bags import BagReader, BagWriter

    fields = example_fields()
    path = tmp_path / "raw.mcap"
    with BagWriter(path) as bag:
        for type_name, value in fields.items():
            data = serialize_message(convert.to_ros(type_name, value))  # what a raw=True subscription delivers
            bag.write_serialized(f"/raw/{type_name.rsplit('/', 1)[1]}", type_name, data, STAMP)
    read = {m.type_name: m for m in BagReader(path, strict=True).messages()}
    assert set(read) == set(fields)
    for type_name, message in read.items():
        assert_fields_equal(normalized(convert.fields_of(message.msg)), fields[type_name])
        assert message.stamp_ns == STAMP


def test_roi_masks_survive_the_wire() -> None:
    fields = example_fields()["flora_msgs/msg/RoiArray"]
    msg = deserialize_message(serialize_message(convert.to_ros("flora_msgs/msg/RoiArray", fields)),
                              convert.ros_message_class("flora_msgs/msg/RoiArray"))
    masks = convert.roi_masks_from_msg(msg)
    assert masks[1] is None
    np.testing.assert_array_equal(masks[0], np.eye(3, 4, dtype=bool))
    names, boxes, _ = convert.rois_from_msg(msg)
    assert names == ("gripper", "object") and list(msg.methods) == ["sift", "moves_with:gripper"]
    np.testing.assert_allclose(boxes[1], [50, 60, 7.5, 8.25])
