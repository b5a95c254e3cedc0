"""sim_franka → camera → tracker as real processes: one FlowState per frame, stamps matching the camera's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.cli import main as flora_main
from flora_msgs_py import convert, sensors
from tests.integration.ros_harness import launch

pytestmark = pytest.mark.slow



def test_one_flow_per_frame_with_the_camera_stamps(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.msg import FlowState, RgbdFrame, RoiArray
    from flora_msgs.srv import ResetEpisode
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import Image, JointState

    spec = tmp_path / "box_open.roi.yaml"
    assert flora_main(["roi", "from-sim", "--task", "box_open", "--out", str(spec)]) == 0
    launcher = participant.watch(launch([
        {"name": "sim_franka", "module": "flora_nodes.sim_franka", "parameters": {"task": "box_open"}},
        {"name": "camera", "module": "flora_nodes.camera"},
        {"name": "tracker", "module": "flora_nodes.tracker", "parameters": {"roi_spec": str(spec)}},
    ], tmp_path / "logs", ros_env))
    images = participant.record(Image, "/camera/camera/color/image_raw")
    flows = participant.record(FlowState, "/flora/flow")
    rois = participant.record(RoiArray, "/flora/rois")
    poses = participant.record(PoseStamped, "/franka_robot_state_broadcaster/current_pose")
    events = participant.event_publisher()
    target = participant.publisher(PoseStamped, "/cartesian_impedance_controller/equilibrium_pose")
    gripper = participant.publisher(JointState, "/flora/gripper/joint_command")
    try:
        node = participant.node
        participant.spin_until(lambda: node.count_subscribers("/flora/rgbd") >= 1
                               and node.count_subscribers("/camera/camera/color/image_raw") >= 2
                               and events.get_subscription_count() >= 1 and target.get_subscription_count() >= 1,
                               90, "sim, camera and tracker")
        # Discovery seen from here does not prove the sim → camera → tracker links have matched each other:
        # a warm-up episode whose frame reaches /flora/rgbd shows the path is live before the measured one.
        rgbd = participant.record(RgbdFrame, "/flora/rgbd")
        participant.spin_until(lambda: participant.node.count_publishers("/flora/rgbd") >= 1, 60, "camera output")
        for _ in range(30):  # a frame published before our subscription matched is lost: reset until one arrives
            participant.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(seed=2))
            participant.spin_for(2.0)
            if rgbd:
                break
        assert rgbd, "no warm-up frame came through the camera"
        participant.spin_for(0.5)
        reply = participant.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(seed=3))
        start = reply.first_frame_stamp.sec * 1_000_000_000 + reply.first_frame_stamp.nanosec
        participant.spin_for(0.3)  # the START arrives after the episode's first frame: it must not be lost
        events.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_START, reply.episode, start, task="box_open", seed=3)))
        participant.spin_until(lambda: len(flows) >= 1, 60, "the episode's first flow")
        for _ in range(5):  # move down towards the box: the gripper RoI moves in the flow
            count = len(flows)
            position, quaternion = sensors.pose_from_msg(poses[-1])
            last = convert.stamp_ns_of(poses[-1])
            gripper.publish(convert.to_ros("sensor_msgs/msg/JointState",
                                           sensors.joint_state_fields(["gripper"], [0.08], last)))
            target.publish(convert.to_ros("geometry_msgs/msg/PoseStamped", sensors.pose_stamped_fields(
                position + np.array([0.0, 0.0, -0.015]), quaternion, last, "base")))
            participant.spin_until(lambda c=count: len(flows) > c, 60, "the next flow")
        # The pose of the last frame comes on its own topic and may trail that frame's flow under load.
        participant.spin_until(lambda: convert.stamp_ns_of(flows[-1]) in {convert.stamp_ns_of(m) for m in poses},
                               30, "the last frame's pose")
        assert launcher.poll() is None
    finally:
        launcher.stop()
    episode_images = [convert.stamp_ns_of(m) for m in images if convert.stamp_ns_of(m) >= start]
    flow_stamps = [convert.stamp_ns_of(m) for m in flows]
    assert flow_stamps == episode_images  # one flow per camera frame of the episode, same stamps
    assert [m.step for m in flows] == list(range(len(flows)))
    assert all(m.episode == reply.episode for m in flows)
    assert len(rois) == 1 and list(rois[0].names) == ["gripper", "handle", "box"]
    first, last = convert.motion_flow_from_msg(flows[0]), convert.motion_flow_from_msg(flows[-1])
    # The gripper's height from its tool point, the last of its points (flora.flow.tool_point): the median
    # of all its points mixes in the last known places of points lost on the way (half the drop, measured).
    assert last.roi_visible("gripper")[-1]
    dz = last.roi_points("gripper")[-1, 2] - first.roi_points("gripper")[-1, 2]
    by_stamp = {convert.stamp_ns_of(m): sensors.pose_from_msg(m)[0] for m in poses}
    true_dz = by_stamp[flow_stamps[-1]][2] - by_stamp[flow_stamps[0]][2]  # the TCP's own drop, world z
    assert true_dz < -0.01, "the arm was commanded down"
    # z of the canonical frame is the table normal, so the gripper's canonical height follows the drop.
    assert abs(dz - true_dz) < 0.015, f"canonical height change {dz:+.3f} m vs the TCP's {true_dz:+.3f} m"
    box_shift = np.linalg.norm(np.median(last.roi_points("box"), 0) - np.median(first.roi_points("box"), 0))
    assert box_shift < 0.01  # the fixed box stays put in the object-centric frame
