"""potential + reward nodes as real processes give exactly what offline scoring gives for the same episode."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flora.reward import score_episode
from flora_msgs_py import convert
from tests.integration.ros_harness import launch
from tests.unit.test_reward import FRAGILE, REACH, STAGED, approach, artifact

STEP_NS = 100_000_000



@pytest.mark.parametrize(("source", "confirm"), [(REACH, False), (FRAGILE, False), (STAGED, True)],
                         ids=["reach", "fragile", "confirmed"])
def test_online_rewards_equal_offline_scores(tmp_path: Path, ros_env: dict, participant, source: str,
                                             confirm: bool) -> None:
    from flora_msgs.msg import FlowState, PotentialState, RewardState, SuccessSignal

    art = artifact(source)
    path = art.save(tmp_path / "reward.yaml")
    launcher = participant.watch(launch([
        {"name": "potential", "module": "flora_nodes.potential", "parameters": {"artifact": str(path)}},
        {"name": "reward", "module": "flora_nodes.reward",
         "parameters": {"artifact": str(path), "confirm_success": confirm}},
    ], tmp_path / "logs", ros_env))
    try:
        rewards = participant.record(RewardState, "/flora/reward")
        potentials = participant.record(PotentialState, "/flora/potential")
        flows_pub = participant.publisher(FlowState, "/flora/flow")
        success_pub = participant.publisher(SuccessSignal, "/flora/success")
        participant.spin_until(lambda: flows_pub.get_subscription_count() >= 1
                               and success_pub.get_subscription_count() >= 1
                               and participant.node.count_publishers("/flora/reward") >= 1, 60, "the reward nodes")
        flows = approach(12)
        # With confirm_success a success signal before the program's last stage (step 4) is refused.
        successes = [False] * 11 + [True] if not confirm else [False] * 4 + [True] + [False] * 6 + [True]
        def send_warm_up(episode: int) -> None:  # two frames: a first frame and one the node can reward
            for step in (0, 1):
                stamp = episode * 1_000_000_000 + step * STEP_NS
                success_pub.publish(convert.to_ros("flora_msgs/msg/SuccessSignal",
                                                   convert.success_signal_fields(False, "test", stamp, episode, step)))
                flows_pub.publish(convert.to_ros("flora_msgs/msg/FlowState",
                                                 convert.flow_state_fields(flows[0], stamp, episode, step)))

        warm_up = participant.warm_up(send_warm_up, lambda e: any(r.episode == e for r in rewards), 60,
                                      "the reward topic")
        episodes = (warm_up + 1, warm_up + 2)
        for episode in episodes:  # two episodes: the second must restart o_0 and the shaper
            base = episode * 10 * 1_000_000_000  # 12 frames of 0.1 s never reach the next base
            for step, (flow, success) in enumerate(zip(flows, successes, strict=True)):
                stamp = base + step * STEP_NS
                # Success first for odd steps, flow first for even ones: pairing must not care.
                msgs = [(success_pub, convert.success_signal_fields(success, "test", stamp, episode, step),
                         "flora_msgs/msg/SuccessSignal"),
                        (flows_pub, convert.flow_state_fields(flow, stamp, episode, step), "flora_msgs/msg/FlowState")]
                for pub, fields, type_name in msgs if step % 2 else msgs[::-1]:
                    pub.publish(convert.to_ros(type_name, fields))
            participant.spin_until(lambda e=episode: sum(r.episode == e for r in rewards) >= len(flows) - 1, 30,
                                   f"the rewards of episode {episode}")
        # Points travel as float32: score exactly what the nodes received.
        on_the_wire = [convert.motion_flow_from_msg(SimpleNamespace(**convert.flow_state_fields(f, 0, 0, 0)))
                       for f in flows]
        expected = score_episode(art, on_the_wire, successes, confirm_success=confirm)
        assert len(expected) == len(flows)  # the early signal of the confirmed case did not end it
        for episode in episodes:
            got = [r for r in rewards if r.episode == episode]
            assert [r.step for r in got] == [row.step for row in expected[1:]]
            np.testing.assert_allclose([r.reward for r in got], [row.reward for row in expected[1:]], atol=1e-12)
            np.testing.assert_allclose([r.potential for r in got], [row.potential for row in expected[1:]])
            assert [r.milestone for r in got] == [row.milestone for row in expected[1:]]
            assert got[-1].done and got[-1].success and not any(r.done or r.success for r in got[:-1])
        invalid = [p for p in potentials if not p.valid and p.episode in episodes]
        assert bool(invalid) == (source is FRAGILE)
        assert all("NaN" in p.error for p in invalid)
        assert launcher.poll() is None
    finally:
        launcher.stop()
