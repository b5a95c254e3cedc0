"""bag_player → camera → roi → tracker as real processes, on a recorded sim episode.

One FlowState per camera frame with the frame's stamp, the RoIs from the roi node (latched for late
subscribers), rerun recordings written; the player's own options (allow-list, remap, rate 0, a
truncated bag); and a reference that does not match the scene failing loudly instead of tracking.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from flora.bags import BagReader
from flora.cli import main as flora_main
from flora.robot.topics import CameraTopics, FloraTopics
from flora.viz import recorded_entities
from flora_msgs_py import convert
from tests.integration.ros_harness import launch, node_log

pytestmark = pytest.mark.slow
CAM, FLORA = CameraTopics(), FloraTopics()


def record_bag(out: Path, task: str = "box_open", image_size: int = 224) -> Path:
    assert flora_main(["sim", "record", "--task", task, "--episodes", "1", "--out", str(out),
                       "--image-size", str(image_size)]) == 0
    (bag,) = sorted(out.glob("*.mcap"))
    return bag


def player(bag: Path, **parameters) -> dict:
    return {"name": "bag_player", "module": "flora_nodes.bag_player", "main": True,
            "parameters": {"bag": str(bag), "wait_timeout_s": 60.0, **parameters}}


def pipeline(spec: Path, tmp_path: Path, tracker_remappings: dict | None = None) -> list[dict]:
    return [
        {"name": "camera", "module": "flora_nodes.camera", "parameters": {"rerun": str(tmp_path / "camera.rrd")}},
        {"name": "roi", "module": "flora_nodes.roi",
         "parameters": {"roi_spec": str(spec), "rerun": str(tmp_path / "roi.rrd")}},
        {"name": "tracker", "module": "flora_nodes.tracker", "remappings": tracker_remappings or {},
         "parameters": {"roi_spec": str(spec), "roi_source": "topic", "rerun": str(tmp_path / "tracker.rrd")}},
    ]


def wait_for_pipeline(participant, rgbd_subscribers: int = 2, event_subscribers: int = 2) -> None:
    node = participant.node
    participant.spin_until(lambda: node.count_subscribers(FLORA.rgbd) >= rgbd_subscribers  # roi, tracker (, test)
                           and node.count_subscribers(FLORA.episode_event) >= event_subscribers
                           and node.count_subscribers(CAM.color) >= 1 and node.count_subscribers(CAM.depth) >= 1
                           and node.count_subscribers(FLORA.rois) >= 2 and node.count_publishers(FLORA.rois) >= 1,
                           90, "camera, roi and tracker")


def test_bag_replay_gives_one_flow_per_frame_with_roi_node_rois(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.msg import FlowState, RgbdFrame, RoiArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    spec = tmp_path / "box_open.roi.yaml"
    assert flora_main(["roi", "from-sim", "--task", "box_open", "--out", str(spec)]) == 0
    bag = record_bag(tmp_path / "bags")
    recorded = [m.stamp_ns for m in BagReader(bag).messages([CAM.color])]
    frames = participant.record(RgbdFrame, FLORA.rgbd)
    flows = participant.record(FlowState, FLORA.flow)
    rois = participant.record(RoiArray, FLORA.rois)
    graph = participant.watch(launch(pipeline(spec, tmp_path), tmp_path / "logs", ros_env))
    replay = None
    try:
        wait_for_pipeline(participant, rgbd_subscribers=3)
        replay = participant.watch(launch([player(bag, rate=1.0, wait_for=[CAM.color, CAM.depth, CAM.camera_info,
                                                                           FLORA.episode_event])],
                                          tmp_path / "logs_player", ros_env))
        participant.spin_until(lambda: replay.finished, 120, "the bag to be played")
        participant.spin_until(lambda: len(flows) >= len(frames) == len(recorded), 120,
                               lambda: f"a flow for every frame ({len(recorded)} recorded, {len(frames)} frames, "
                                       f"{len(flows)} flows)")
        participant.spin_for(0.5)  # nothing more may come
        # Late joiner: the roi node's RoiArray is latched (transient local).
        late = []
        participant.node.create_subscription(RoiArray, FLORA.rois, late.append, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        participant.spin_until(lambda: len(late) >= 1, 20, "the latched RoiArray")
        assert graph.poll() is None
        publishers = {i.node_name for i in participant.node.get_publishers_info_by_topic(FLORA.rois)}
    finally:
        graph.stop()
        if replay is not None:
            replay.stop()
    frame_stamps = [convert.stamp_ns_of(m) for m in frames]
    assert frame_stamps == recorded  # the player kept the recorded stamps, the camera paired every frame
    assert [convert.stamp_ns_of(m) for m in flows] == frame_stamps  # one flow per frame, same stamps
    assert [m.step for m in flows] == list(range(len(flows)))
    assert {m.episode for m in flows} == {1}
    assert publishers == {"roi"}  # in topic mode the tracker publishes no RoIs of its own
    assert len(rois) == 1 and rois[0].episode == 1 and list(rois[0].names) == ["gripper", "handle", "box"]
    assert convert.stamp_ns_of(rois[0]) == frame_stamps[0]  # relocated on the episode's first frame
    assert min(rois[0].scores) > 0 and any(m.height > 0 for m in rois[0].masks)
    assert len(late) == 1 and late[0].episode == 1
    assert "given gripper" in node_log(graph, "tracker")
    # Rerun: each node wrote its recording (flushed when it stopped).
    camera, roi, tracker = (recorded_entities(tmp_path / f"{n}.rrd") for n in ("camera", "roi", "tracker"))
    assert camera["/camera/rgb"] == camera["/camera/depth"] == len(frames)
    assert roi["/camera/rois"] == 1
    assert tracker["/flow/points"] == len(flows) and tracker["/camera/rois"] == 1


def test_a_start_the_tracker_missed_is_taken_from_the_roi_nodes_rois(tmp_path: Path, ros_env: dict,
                                                                     participant) -> None:
    """The tracker never hears the START (its event topic remapped away), the roi node does: the
    RoiArray starts the episode on the frame it was relocated on, and every frame gets its flow."""
    from flora_msgs.msg import FlowState, RgbdFrame, RoiArray

    spec = tmp_path / "box_open.roi.yaml"
    assert flora_main(["roi", "from-sim", "--task", "box_open", "--out", str(spec)]) == 0
    bag = record_bag(tmp_path / "bags")
    frames = participant.record(RgbdFrame, FLORA.rgbd)
    flows = participant.record(FlowState, FLORA.flow)
    rois = participant.record(RoiArray, FLORA.rois)
    graph = participant.watch(launch(pipeline(spec, tmp_path, {FLORA.episode_event: "/flora/unheard_events"}),
                                     tmp_path / "logs", ros_env))
    replay = None
    try:
        wait_for_pipeline(participant, rgbd_subscribers=3, event_subscribers=1)
        replay = participant.watch(launch([player(bag, rate=1.0, wait_for=[CAM.color, CAM.depth, CAM.camera_info,
                                                                           FLORA.episode_event])],
                                          tmp_path / "logs_player", ros_env))
        participant.spin_until(lambda: replay.finished, 120, "the bag to be played")
        participant.spin_until(lambda: len(flows) >= len(frames) > 0, 120,
                               lambda: f"a flow for every frame ({len(frames)} frames, {len(flows)} flows)")
        participant.spin_for(0.5)
    finally:
        graph.stop()
        if replay is not None:
            replay.stop()
    assert len(rois) == 1 and convert.stamp_ns_of(rois[0]) == convert.stamp_ns_of(frames[0])
    assert [convert.stamp_ns_of(m) for m in flows] == [convert.stamp_ns_of(m) for m in frames]
    assert [m.step for m in flows] == list(range(len(flows))) and {m.episode for m in flows} == {1}
    assert "no START heard" in node_log(graph, "tracker")


def test_rois_later_than_the_tracker_can_wait_cost_frames_not_the_episode(tmp_path: Path, ros_env: dict,
                                                                         participant) -> None:
    """The roi node's RoiArray reaches the tracker only after the whole bag: the tracker holds the episode's
    first frames (``roi_wait_frames``), drops the later ones with an error, and starts on the first frame."""
    from flora_msgs.msg import FlowState, RgbdFrame, RoiArray

    from flora_nodes.roi import roi_qos

    spec = tmp_path / "box_open.roi.yaml"
    assert flora_main(["roi", "from-sim", "--task", "box_open", "--out", str(spec)]) == 0
    bag = record_bag(tmp_path / "bags")
    wait_frames = 8
    frames = participant.record(RgbdFrame, FLORA.rgbd)
    flows = participant.record(FlowState, FLORA.flow)
    late_rois = participant.record(RoiArray, "/flora/rois_late")
    nodes = [
        {"name": "camera", "module": "flora_nodes.camera"},
        {"name": "roi", "module": "flora_nodes.roi", "remappings": {FLORA.rois: "/flora/rois_late"},
         "parameters": {"roi_spec": str(spec)}},
        {"name": "tracker", "module": "flora_nodes.tracker",
         "parameters": {"roi_spec": str(spec), "roi_source": "topic", "roi_wait_frames": wait_frames}},
    ]
    graph = participant.watch(launch(nodes, tmp_path / "logs", ros_env))
    forward = participant.publisher(RoiArray, FLORA.rois, roi_qos(8))
    replay = None
    try:
        node = participant.node
        participant.spin_until(lambda: node.count_subscribers(FLORA.rgbd) >= 3 and node.count_subscribers(FLORA.rois)
                               >= 1 and node.count_subscribers(FLORA.episode_event) >= 2, 90, "camera, roi and tracker")
        replay = participant.watch(launch([player(bag, rate=2.0, wait_for=[CAM.color, CAM.depth, CAM.camera_info,
                                                                           FLORA.episode_event])],
                                          tmp_path / "logs_player", ros_env))
        participant.spin_until(lambda: replay.finished and len(late_rois) == 1, 120, "the bag and the roi node's RoIs")
        participant.spin_until(lambda: len(frames) > wait_frames + 5, 30, "the frames")
        assert flows == []  # everything waited for the RoIs
        forward.publish(late_rois[0])
        participant.spin_until(lambda: len(flows) >= wait_frames, 60,
                               lambda: f"the held frames' flows ({len(flows)} of {wait_frames})")
        participant.spin_for(1.0)
    finally:
        graph.stop()
        if replay is not None:
            replay.stop()
    assert [convert.stamp_ns_of(m) for m in flows] == [convert.stamp_ns_of(m) for m in frames[:wait_frames]]
    assert [m.step for m in flows] == list(range(wait_frames)) and {m.episode for m in flows} == {1}
    assert f"after {wait_frames} frames: frame" in node_log(graph, "tracker")


def test_a_reference_that_does_not_match_the_scene_fails_loudly(tmp_path: Path, ros_env: dict, participant) -> None:
    """peg_insert's reference against a box_open scene: no RoIs, no flow, the failure named in the logs."""
    from flora_msgs.msg import FlowState, RoiArray

    spec = tmp_path / "peg_insert.roi.yaml"
    assert flora_main(["roi", "from-sim", "--task", "peg_insert", "--out", str(spec)]) == 0
    bag = record_bag(tmp_path / "bags")
    flows = participant.record(FlowState, FLORA.flow)
    rois = participant.record(RoiArray, FLORA.rois)
    graph = participant.watch(launch(pipeline(spec, tmp_path), tmp_path / "logs", ros_env))
    replay = None
    try:
        wait_for_pipeline(participant)
        replay = participant.watch(launch([player(bag, rate=2.0, topics=[CAM.color, CAM.depth, CAM.camera_info,
                                                                          FLORA.episode_event],
                                                  wait_for=[CAM.color, FLORA.episode_event])],
                                          tmp_path / "logs_player", ros_env))
        participant.spin_until(lambda: replay.finished and len(rois) >= 1, 120, "the bag and the roi node's verdict")
        participant.spin_until(lambda: "episode skipped" in node_log(graph, "tracker"), 60, "the tracker to skip")
        participant.spin_for(1.0)
        assert graph.poll() is None  # a failed relocation costs the episode, not the node
    finally:
        graph.stop()
        if replay is not None:
            replay.stop()
    assert len(rois) == 1 and rois[0].episode == 1 and list(rois[0].names) == []  # the explicit failure
    assert flows == []
    roi_log = node_log(graph, "roi")
    assert "RelocationError" in roi_log and "relocation of RoI" in roi_log and "score" in roi_log


def test_player_allow_list_remap_and_truncated_bag(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.msg import EpisodeEvent
    from sensor_msgs.msg import Image

    bag = record_bag(tmp_path / "bags", image_size=48)
    full = [m.stamp_ns for m in BagReader(bag).messages([CAM.color])]
    cut = tmp_path / "cut.mcap"
    data = bag.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # a recording that died half way
    reader = BagReader(cut)
    readable = [m.stamp_ns for m in reader.messages([CAM.color])]
    assert reader.truncated and 0 < len(readable) < len(full)
    colours = participant.record(Image, "/replayed/color")
    depths = participant.record(Image, CAM.depth)
    events = participant.record(EpisodeEvent, FLORA.episode_event)
    replay = participant.watch(launch([player(cut, rate=0.0, topics=[CAM.color, FLORA.episode_event],
                                              remaps=[f"{CAM.color}:=/replayed/color"],
                                              wait_for=["/replayed/color", FLORA.episode_event],
                                              start_delay_s=2.0)],
                                      tmp_path / "logs", ros_env))
    try:
        participant.spin_until(lambda: replay.finished, 60, "the player to finish")
        participant.spin_until(lambda: len(colours) >= len(readable), 20, "every readable frame")
        participant.spin_for(0.3)
    finally:
        replay.stop()
    assert [convert.stamp_ns_of(m) for m in colours] == readable  # in order, stamps as recorded
    assert depths == []  # not in the allow-list
    assert [m.event for m in events] == [convert.EPISODE_START]  # the END was in the lost half
    log = node_log(replay, "bag_player")
    assert f"{cut}: truncated or corrupt" in log


def test_player_fails_naming_topics_nobody_listens_to(tmp_path: Path, ros_env: dict) -> None:
    bag = record_bag(tmp_path / "bags", image_size=48)
    replay = launch([player(bag, wait_for=[CAM.color], wait_timeout_s=1.0)], tmp_path / "logs", ros_env)
    try:
        assert replay.wait(timeout_s=60) is not None and not replay.finished
    finally:
        replay.stop()
    assert f"no subscriber on ['{CAM.color}']" in node_log(replay, "bag_player")
