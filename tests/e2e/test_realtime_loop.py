"""The real node graph in realtime against the MuJoCo sim in realtime mode, with RealSense-format camera topics
and the operator as the success source: several episodes run, every control step is accounted for (a transition
assembled or a frame dropped), every transition has its reward, and success is recorded exactly where the
operator (this test) declared it."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from flora_msgs_py import convert, sensors
from tests.e2e.graphs import episodes, realtime_overrides, start_graph
from tests.integration.ros_harness import TestParticipant

pytestmark = pytest.mark.slow
MAX_EPISODE_STEPS = 12
MAX_ENV_STEPS = 40
DECLARE = (2, 4)  # the operator declares the 2nd and the 4th episode successful (counted from the first START)
DECLARE_AFTER_ACTIONS = 3  # ... once the learner has acted this often in it


def first_message(participant: TestParticipant, msg_type: type, topic: str):
    got: list = []
    sub = participant.node.create_subscription(msg_type, topic, got.append, 10)
    participant.spin_until(lambda: bool(got), 120, f"a message on {topic}")
    participant.node.destroy_subscription(sub)
    return got[0]


def test_realtime_loop_accounts_for_every_step(tmp_path: Path, ros_env: dict) -> None:
    from flora_msgs.msg import Action, EpisodeEvent, RgbdFrame
    from sensor_msgs.msg import Image
    from std_msgs.msg import Bool

    launcher = start_graph("sim_realtime.yaml", realtime_overrides(
        tmp_path, max_episode_steps=MAX_EPISODE_STEPS, max_env_steps=MAX_ENV_STEPS), tmp_path / "logs", ros_env)
    participant = TestParticipant(int(ros_env["ROS_DOMAIN_ID"]), "operator")
    declared: set[int] = set()
    try:
        participant.watch(launcher)
        events = participant.record(EpisodeEvent, "/flora/episode_event")
        actions = participant.record(Action, "/flora/action")
        operator = participant.publisher(Bool, "/flora/operator/success")
        # The camera topics are in RealSense format; the camera node forwards rgb8 + metric depth.
        color = first_message(participant, Image, "/camera/camera/color/image_raw")
        depth = first_message(participant, Image, "/camera/camera/aligned_depth_to_color/image_raw")
        assert (color.encoding, depth.encoding) == ("bgr8", "16UC1")
        frame = first_message(participant, RgbdFrame, "/flora/rgbd")
        assert (frame.color.encoding, frame.depth.encoding) == ("rgb8", "32FC1")
        assert 0.2 < float(sensors.image_from_msg(frame.depth)[112, 112]) < 3.0  # metres, not millimetres
        participant.spin_until(lambda: operator.get_subscription_count() >= 1, 60, "the success node")

        def operate() -> bool:
            starts = [e.episode for e in events if e.event == convert.EPISODE_START]
            for k in DECLARE:
                if len(starts) >= k and starts[k - 1] not in declared:
                    episode = starts[k - 1]
                    if sum(a.episode == episode for a in actions) >= DECLARE_AFTER_ACTIONS:
                        operator.publish(Bool(data=True))
                        declared.add(episode)
            return launcher.finished

        participant.spin_until(operate, 240, f"the learner to reach {MAX_ENV_STEPS} env steps")
    finally:
        participant.close()
        launcher.stop()

    rows = episodes(tmp_path / "run")
    with (tmp_path / "run" / "steps.csv").open() as f:
        step_rows = list(csv.DictReader(f))
    print("\nepisode steps assembled dropped skipped summed success")
    for r in rows:
        print(f"{r['episode']:>7} {r['steps']:>5} {r['transitions_assembled']:>9} {r['frames_dropped']:>7} "
              f"{r['frames_skipped']:>7} {r['rewards_summed']:>6} {r['success']:>7}")
    assert len(rows) >= max(DECLARE) + 1 and len(declared) == len(DECLARE)
    for r in rows:
        assembled, dropped = int(r["transitions_assembled"]), int(r["frames_dropped"])
        assert r["clock_mode"] == "realtime" and r["valid"] == "1", r
        assert int(r["steps"]) == assembled + dropped, r  # every control step accounted for
        assert int(r["transitions_kept"]) == assembled > 0
        assert int(r["rewards_summed"]) <= int(r["frames_skipped"]) + int(r["frames_incomplete"])
        rewards = [float(s["reward"]) for s in step_rows if s["episode"] == r["episode"]]
        assert len(rewards) == assembled and all(math.isfinite(x) for x in rewards)  # a reward for each
        assert math.isclose(sum(rewards), float(r["return"]), abs_tol=1e-5)
        if int(r["episode"]) in declared:
            assert r["success"] == "1" and assembled < MAX_EPISODE_STEPS, r  # ended by the operator's success
        else:
            assert r["success"] == "0" and assembled == MAX_EPISODE_STEPS, r  # ended by the time limit
    assert int(rows[-1]["env_steps"]) == sum(int(r["transitions_assembled"]) for r in rows) >= MAX_ENV_STEPS
    assert any(int(r["updates"]) > 0 for r in rows) and rows[-1]["critic_loss"] != ""  # the learner trained
