"""`flora sim record`: one bag per episode, readable by plain mcap_ros2, ending with success for scripted demos."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap_ros2.reader import read_ros2_messages

from flora.cli import main
from flora.sim import TASKS


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_scripted_demos_record_and_end_in_success(task: str, tmp_path: Path) -> None:
    out = tmp_path / "demos"
    assert main(["sim", "record", "--task", task, "--episodes", "2", "--seed", "0", "--out", str(out),
                 "--image-size", "64"]) == 0
    bags = sorted(out.glob("*.mcap"))
    assert len(bags) == 2
    for bag in bags:
        topics: dict[str, list] = {}
        for item in read_ros2_messages(str(bag)):  # plain mcap_ros2, no flora code in the way
            topics.setdefault(item.channel.topic, []).append(item.ros_msg)
        frames = len(topics["/camera/camera/color/image_raw"])
        assert frames > 2
        for topic in ("/camera/camera/aligned_depth_to_color/image_raw", "/camera/camera/color/camera_info",
                      "/joint_states", "/franka_robot_state_broadcaster/current_pose", "/flora/success",
                      "/sim/ground_truth/state"):
            assert len(topics[topic]) == frames, topic
        assert len(topics["/flora/action"]) == frames - 1
        assert topics["/flora/success"][-1].success is True
        events = topics["/flora/episode_event"]
        assert [e.event for e in events] == [0, 1] and events[-1].success is True
        assert topics["/camera/camera/aligned_depth_to_color/image_raw"][0].encoding == "32FC1"
        truth = topics["/sim/ground_truth/state"]
        assert truth[-1].progress == pytest.approx(1.0) and truth[0].progress < 0.5


def test_bad_names_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "record", "--task", "no_such_task", "--out", str(tmp_path)]) == 2
    assert "unknown task 'no_such_task'" in capsys.readouterr().out
    assert main(["sim", "record", "--task", "box_open", "--variant", "sideways", "--out", str(tmp_path)]) == 2
    assert "sideways" in capsys.readouterr().out
