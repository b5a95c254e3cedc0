"""potential → success → reward as real processes: the operator's topic and the potential dwell end episodes.

The test plays the tracker (FlowState per frame) and the operator (std_msgs/Bool); the success node
must answer every frame with a SuccessSignal of the same stamp, and the reward node must end the
episode on it.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from flora_msgs_py import convert
from tests.builders import make_flow
from tests.integration.ros_harness import TestParticipant, launch
from tests.unit.test_reward import REACH, approach, artifact

pytestmark = pytest.mark.slow
STEP_NS = 100_000_000
NS_PER_S = 1_000_000_000


def graph(path: Path, **success: object) -> list[dict]:
    return [
        {"name": "potential", "module": "flora_nodes.potential", "parameters": {"artifact": str(path)}},
        {"name": "success", "module": "flora_nodes.success", "parameters": success},
        {"name": "reward", "module": "flora_nodes.reward", "parameters": {"artifact": str(path)}},
    ]


class Chain:
    def __init__(self, participant: TestParticipant) -> None:
        from flora_msgs.msg import FlowState, RewardState, SuccessSignal
        from std_msgs.msg import Bool

        self.p = participant
        self.successes = participant.record(SuccessSignal, "/flora/success")
        self.rewards = participant.record(RewardState, "/flora/reward")
        self.flows = participant.publisher(FlowState, "/flora/flow")
        self.operator = participant.publisher(Bool, "/flora/operator/success")
        node = participant.node
        participant.spin_until(lambda: self.flows.get_subscription_count() >= 1
                               and node.count_subscribers("/flora/potential") >= 2
                               and node.count_subscribers("/flora/success") >= 2
                               and node.count_publishers("/flora/reward") >= 1, 60, "the potential, success, reward")
        # Seen is not yet matched back (the harness's ``warm_up``); the tests' episodes follow the warm-ups
        # (``base``).
        warm = make_flow({"gripper": [0.3, 0.0, 0.1], "object": [0.0, 0.0, 0.1]})

        def send_warm_up(episode: int) -> None:
            for step in (0, 1):
                stamp = episode * 10 * NS_PER_S + step * STEP_NS
                self.flows.publish(convert.to_ros("flora_msgs/msg/FlowState",
                                                  convert.flow_state_fields(warm, stamp, episode, step)))

        self.base = participant.warm_up(send_warm_up, lambda e: any(r.episode == e for r in self.rewards), 60,
                                        "the reward topic through potential and success")

    def frame(self, flow, episode: int, step: int) -> int:
        """Send the frame of the test's ``episode`` (numbered after the warm-ups) and wait for its success signal."""
        episode = self.base + episode
        stamp = episode * 10 * NS_PER_S + step * STEP_NS
        self.flows.publish(convert.to_ros("flora_msgs/msg/FlowState", convert.flow_state_fields(flow, stamp,
                                                                                                 episode, step)))
        self.p.spin_until(lambda: any(convert.stamp_ns_of(s) == stamp for s in self.successes), 20,
                          f"the success signal of episode {episode} step {step}")
        return stamp

    def of(self, episode: int) -> list:
        return [s for s in self.successes if s.episode == self.base + episode]


def test_operator_topic_ends_the_episode_and_only_that_one(tmp_path: Path, ros_env: dict, participant) -> None:
    from std_msgs.msg import Bool

    path = artifact(REACH).save(tmp_path / "reward.yaml")
    launcher = participant.watch(launch(graph(path, source="operator_topic"), tmp_path / "logs", ros_env))
    try:
        chain = Chain(participant)
        participant.spin_until(lambda: chain.operator.get_subscription_count() >= 1, 30, "the operator topic")
        flows = approach(10)
        for step, flow in enumerate(flows[:6]):
            chain.frame(flow, 1, step)
        chain.operator.publish(Bool(data=True))  # the operator saw the task done
        participant.spin_until(lambda: launcher.log_dir.joinpath("success.log").read_text().count("declared") >= 1,
                               20, "the success node to hear the operator")
        for step, flow in enumerate(flows[6:], start=6):
            chain.frame(flow, 1, step)
        signals = chain.of(1)
        assert [s.step for s in signals] == list(range(10))  # one signal per frame, in order
        assert [s.success for s in signals] == [False] * 6 + [True] * 4
        assert {s.source for s in signals} == {"operator_topic"}
        participant.spin_until(lambda: any(r.done for r in chain.rewards), 20, "the reward node to end the episode")
        ended = [r for r in chain.rewards if r.done]
        assert ended[0].step == 6 and ended[0].success and ended[0].episode == chain.base + 1

        for step, flow in enumerate(flows):  # the next episode: the operator said nothing
            chain.frame(flow, 2, step)
        assert [s.success for s in chain.of(2)] == [False] * 10
        assert launcher.poll() is None
    finally:
        launcher.stop()


def test_potential_dwell_declares_success_after_the_final_milestone_holds(tmp_path: Path, ros_env: dict,
                                                                          participant) -> None:
    art = artifact(REACH)  # phi_max 1.0: the final milestone is φ ≥ 1.0
    path = art.save(tmp_path / "reward.yaml")
    launcher = participant.watch(launch(graph(path, source="potential_dwell", artifact=str(path), dwell_s=0.3),
                                        tmp_path / "logs", ros_env))
    try:
        chain = Chain(participant)
        at_object = make_flow({"gripper": [0.0, 0.0, 0.1], "object": [0.0, 0.0, 0.1]})
        # The program's value climbs to 1.0 at step 8 (REACH on approach(8) then at the object) and stays there;
        # the reported potential, the median of the last 3 values (flora.reward), gets there at step 9.
        flows = [*approach(8)] + [at_object] * 6
        for step, flow in enumerate(flows):
            chain.frame(flow, 1, step)
        signals = chain.of(1)
        first = next(s.step for s in signals if s.success)
        assert first == 12, [s.success for s in signals]  # 9 + 0.3 s / 0.1 s per frame
        assert all(s.success for s in signals if s.step >= first)
        participant.spin_until(lambda: any(r.done for r in chain.rewards), 20, "the reward node to end the episode")
        assert next(r for r in chain.rewards if r.done).step == 12

        # A touch of the milestone that does not last is no success.
        brief = [*approach(8), at_object, at_object, *approach(8)[2:6]]
        for step, flow in enumerate(brief):
            chain.frame(flow, 2, step)
        assert not any(s.success for s in chain.of(2))
    finally:
        launcher.stop()


def launch_camera_clock(tmp_path: Path, ros_env: dict):
    """The success node as when recording demos: the operator's topic, a signal per colour image."""
    return launch([{"name": "success", "module": "flora_nodes.success",
                    "parameters": {"source": "operator_topic", "clock": "camera"}}], tmp_path / "logs", ros_env)


def test_camera_clock_answers_each_image_for_demonstrations(tmp_path: Path, ros_env: dict, participant) -> None:
    """Recording demos: no reward yet, so the node answers colour images; episodes follow EpisodeEvent START."""
    import numpy as np
    from flora_msgs.msg import SuccessSignal
    from sensor_msgs.msg import Image
    from std_msgs.msg import Bool

    from flora_msgs_py import sensors

    launcher = participant.watch(launch_camera_clock(tmp_path, ros_env))
    try:
        signals = participant.record(SuccessSignal, "/flora/success")
        images = participant.publisher(Image, "/camera/camera/color/image_raw")
        events = participant.event_publisher()
        operator = participant.publisher(Bool, "/flora/operator/success")
        participant.spin_until(lambda: images.get_subscription_count() >= 1 and events.get_subscription_count() >= 1
                               and operator.get_subscription_count() >= 1
                               and participant.recording_from("/flora/success") >= 1, 60, "the success node")
        participant.spin_for(0.3)
        rgb = np.zeros((8, 8, 3), np.uint8)

        def image(stamp: int) -> None:
            # Images go best-effort (as from a camera driver): send again until answered; repeats get no signal.
            msg = convert.to_ros("sensor_msgs/msg/Image", sensors.rgb_image_fields(rgb, stamp, "camera"))
            for _ in range(40):
                images.publish(msg)
                try:
                    participant.spin_until(lambda: any(convert.stamp_ns_of(s) == stamp for s in signals), 0.5,
                                           f"the signal of the image at {stamp}")
                    return
                except TimeoutError:
                    continue
            raise TimeoutError(f"no signal for the image at {stamp} after 40 tries")

        for i in range(4):
            image(NS_PER_S + i * STEP_NS)
        operator.publish(Bool(data=True))
        participant.spin_until(lambda: "declared" in launcher.log_dir.joinpath("success.log").read_text(), 20,
                               "the press")
        for i in range(4, 6):
            image(NS_PER_S + i * STEP_NS)
        start = 5 * NS_PER_S
        events.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_START, 2, start)))
        participant.spin_for(0.5)
        for i in range(3):
            image(start + i * STEP_NS)
        assert [(s.episode, s.step, s.success) for s in signals] == [
            (1, 0, False), (1, 1, False), (1, 2, False), (1, 3, False), (1, 4, True), (1, 5, True),
            (2, 0, False), (2, 1, False), (2, 2, False)]
    finally:
        launcher.stop()


def test_a_start_sent_before_the_node_started_still_reaches_it(tmp_path: Path, ros_env: dict, participant) -> None:
    """EpisodeEvent is transient-local: a node that matches the publisher late still hears the START."""
    import numpy as np
    from flora_msgs.msg import SuccessSignal
    from sensor_msgs.msg import Image

    from flora_msgs_py import sensors

    events = participant.event_publisher()
    start = 7 * NS_PER_S
    events.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
        convert.EPISODE_START, 4, start)))
    launcher = participant.watch(launch_camera_clock(tmp_path, ros_env))
    try:
        signals = participant.record(SuccessSignal, "/flora/success")
        images = participant.publisher(Image, "/camera/camera/color/image_raw")
        participant.spin_until(lambda: images.get_subscription_count() >= 1 and events.get_subscription_count() >= 1
                               and participant.recording_from("/flora/success") >= 1, 60, "the success node")
        # The START's history and the images come on different topics, in no guaranteed order: a frame that
        # arrives first is episode 1's. Send new frames until one is episode 4's; that one must be its step 0.
        for k in range(1, 41):
            images.publish(convert.to_ros("sensor_msgs/msg/Image", sensors.rgb_image_fields(
                np.zeros((8, 8, 3), np.uint8), start + k * STEP_NS, "camera")))
            participant.spin_for(0.5)
            if any(s.episode == 4 for s in signals):
                break
        heard = [(s.episode, s.step) for s in signals if s.episode == 4]
        assert heard[:1] == [(4, 0)], [(s.episode, s.step) for s in signals]
    finally:
        launcher.stop()
