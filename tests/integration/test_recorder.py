"""The recorder node writes what is on the wire to MCAP bags, one per episode, readable after it stops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.bags import BagReader
from flora_msgs_py import convert, sensors
from tests.integration.ros_harness import launch

pytestmark = pytest.mark.slow



def test_recorder_splits_episodes_and_keeps_sim_frames(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.srv import ResetEpisode
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    bags = tmp_path / "bags"
    launcher = participant.watch(launch([
        {"name": "sim_franka", "module": "flora_nodes.sim_franka", "parameters": {"image_size": 48}},
        {"name": "recorder", "module": "flora_nodes.recorder",
         "parameters": {"out_dir": str(bags), "discovery_period_s": 0.1}},
    ], tmp_path / "logs", ros_env))
    events = participant.event_publisher()
    target = participant.publisher(PoseStamped, "/cartesian_impedance_controller/equilibrium_pose")
    gripper = participant.publisher(JointState, "/flora/gripper/joint_command")
    poses = participant.record(PoseStamped, "/franka_robot_state_broadcaster/current_pose")
    try:
        node = participant.node
        participant.spin_until(lambda: node.count_subscribers("/camera/camera/color/image_raw") >= 1
                               and events.get_subscription_count() >= 1 and target.get_subscription_count() >= 1
                               and node.count_subscribers("/franka_robot_state_broadcaster/current_pose") >= 2,
                               60, "sim and recorder")
        participant.spin_for(0.5)
        for episode in (1, 2):
            reply = participant.call(ResetEpisode, "/flora/reset_episode", ResetEpisode.Request(seed=episode))
            stamp = reply.first_frame_stamp.sec * 1_000_000_000 + reply.first_frame_stamp.nanosec
            events.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
                convert.EPISODE_START, episode, stamp, task="box_open", variant="default", seed=episode)))
            participant.spin_for(0.2)
            for _ in range(3):
                count = len(poses)
                participant.spin_until(lambda c=count: len(poses) >= max(c, 1), 20, "a pose")
                position, quaternion = sensors.pose_from_msg(poses[-1])
                last = convert.stamp_ns_of(poses[-1])
                gripper.publish(convert.to_ros("sensor_msgs/msg/JointState",
                                               sensors.joint_state_fields(["gripper"], [0.08], last)))
                target.publish(convert.to_ros("geometry_msgs/msg/PoseStamped", sensors.pose_stamped_fields(
                    position + np.array([0.0, 0.0, 0.01]), quaternion, last, "base")))
                participant.spin_until(lambda c=count: len(poses) > c, 20, "the next frame")
            events.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
                convert.EPISODE_END, episode, convert.stamp_ns_of(poses[-1]), task="box_open", seed=episode)))
            participant.spin_for(0.2)
        participant.spin_for(1.0)  # the recorder holds messages 0.5 s before sorting them into bags
    finally:
        launcher.stop()
    written = sorted(bags.glob("episode_*.mcap"))
    assert [p.name for p in written] == ["episode_00001_box_open_default_seed1.mcap",
                                         "episode_00002_box_open_default_seed2.mcap"]
    for path in written:
        reader = BagReader(path, strict=True)
        counts: dict[str, int] = {}
        for message in reader.messages():
            counts[message.topic] = counts.get(message.topic, 0) + 1
        assert counts["/flora/episode_event"] == 2
        # The reset frame (stamped at START, published before the event) and the three frames after it.
        assert counts.get("/camera/camera/color/image_raw", 0) == 4
        assert counts.get("/sim/ground_truth/state", 0) == 4
