"""Loading demonstration bags into the learning dataset, every bad-input path, and the 60/40 split."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from flora.learning.dataset import DatasetError, Demo, load_demo, load_demos, split
from tests.unit.learning import synthetic


def test_load_demo_reads_flow_success_and_truth(tmp_path: Path) -> None:
    bag = synthetic.write_bag(tmp_path / "a.mcap", seed=3)
    flows, successes, stages, progress = synthetic.episode(3)
    demo = load_demo(bag, synthetic.spec())
    assert demo.length == len(flows)
    assert demo.flow_source == "bag"
    assert demo.flows[0].names == synthetic.ROIS
    np.testing.assert_allclose(demo.flows[5].points, flows[5].points, atol=1e-6)  # float32 on the wire
    np.testing.assert_array_equal(demo.successes, successes)
    np.testing.assert_array_equal(demo.oracle_stages, stages)
    np.testing.assert_allclose(demo.oracle_progress, progress)
    assert demo.first_success == len(flows) - 1
    assert demo.metadata["seed"] == "3"


def test_bag_without_success_topic_warns_and_reads_false(tmp_path: Path) -> None:
    bag = synthetic.write_bag(tmp_path / "a.mcap", seed=1, with_success=False, with_truth=False)
    with pytest.warns(UserWarning, match="no /flora/success"):
        demo = load_demo(bag, synthetic.spec())
    assert not demo.successes.any()
    assert demo.oracle_stages is None


def test_bag_without_flow_or_camera_topics_is_refused_naming_the_file(tmp_path: Path) -> None:
    bag = synthetic.write_bag(tmp_path / "no_flow.mcap", seed=1, with_flow=False)
    with pytest.raises(DatasetError, match=r"no_flow\.mcap.*no /flora/flow topic and no camera topic"):
        load_demo(bag, synthetic.spec())


def test_flow_rois_that_do_not_match_the_spec_are_refused(tmp_path: Path) -> None:
    bag = synthetic.write_bag(tmp_path / "other.mcap", seed=1, names=("gripper", "object", "target"))
    with pytest.raises(DatasetError, match=r"other\.mcap.*lists RoIs \['hand', 'block', 'bin'\].*missing"):
        load_demo(bag, synthetic.spec())


def test_not_mcap_and_truncated_bags_are_skipped_and_the_rest_used(tmp_path: Path) -> None:
    bags = [synthetic.write_bag(tmp_path / f"good{i}.mcap", seed=i) for i in range(3)]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not a bag at all")
    full = synthetic.write_bag(tmp_path / "cut.mcap", seed=9).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full[: len(full) // 2])  # a writer that died mid-episode
    skipped: list[tuple[Path, str]] = []
    out = load_demos([*bags, junk, cut], synthetic.spec(), on_skip=lambda p, r: skipped.append((p, r)))
    assert [d.bag for d in out.demos] == bags
    reasons = dict(skipped)
    assert set(reasons) == {junk, cut}
    assert "junk.mcap" in reasons[junk] and "not an MCAP file" in reasons[junk]
    assert "cut.mcap" in reasons[cut] and "truncated" in reasons[cut]
    assert out.skipped == skipped


def test_skipped_bags_warn_when_no_callback_is_given(tmp_path: Path) -> None:
    bags = [synthetic.write_bag(tmp_path / f"good{i}.mcap", seed=i) for i in range(3)]
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"x" * 100)
    with pytest.warns(UserWarning, match=r"skipping bag: .*junk\.mcap"):
        out = load_demos([*bags, junk], synthetic.spec())
    assert len(out.demos) == 3


def test_fewer_than_three_demos_are_refused(tmp_path: Path) -> None:
    bags = [synthetic.write_bag(tmp_path / f"good{i}.mcap", seed=i) for i in range(2)]
    with pytest.raises(DatasetError, match="needs at least 3 demonstrations"):
        load_demos(bags, synthetic.spec())
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"nope")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(DatasetError, match=r"only 2 of 3 bag\(s\) are usable.*\n  junk\.mcap: .*not an MCAP"):
            load_demos([*bags, junk], synthetic.spec())


def test_a_roi_spec_that_does_not_provide_the_spec_rois_is_refused() -> None:
    class FakeRoiSpec:
        names = ("gripper", "handle", "box")

    with pytest.raises(DatasetError, match="the RoI spec: the task spec 'block_to_bin' lists RoIs"):
        load_demos([Path("a"), Path("b"), Path("c")], synthetic.spec(), roi_spec=FakeRoiSpec())


def test_flow_bag_from_flow_extract_takes_success_from_its_source(tmp_path: Path) -> None:
    from flora.bags import BagReader, BagWriter

    source = synthetic.write_bag(tmp_path / "recording.mcap", seed=2)
    flow_only = tmp_path / "recording.flow.mcap"
    with BagWriter(flow_only, metadata={"flora.flow_extract": {"source": str(source)}}) as out:
        for m in BagReader(source).messages(["/flora/flow"]):
            from flora_msgs_py import convert

            flow = convert.motion_flow_from_msg(m.msg)
            out.write("/flora/flow", "flora_msgs/msg/FlowState",
                      convert.flow_state_fields(flow, m.stamp_ns, 1, 0), m.log_time_ns)
    demo = load_demo(flow_only, synthetic.spec())
    assert demo.succeeded and demo.oracle_stages is not None


def _demos(n: int) -> list[Demo]:
    return [synthetic.demo(i, steps=10) for i in range(n)]


def test_split_is_60_40_by_trajectory_and_seeded() -> None:
    demos = _demos(5)
    train, val = split(demos, seed=0)
    assert (len(train), len(val)) == (3, 2)
    assert {d.name for d in train} | {d.name for d in val} == {d.name for d in demos}
    assert not {d.name for d in train} & {d.name for d in val}
    again = split(demos, seed=0)
    assert [d.name for d in again[0]] == [d.name for d in train]
    others = {tuple(d.name for d in split(demos, seed=s)[0]) for s in range(10)}
    assert len(others) > 1  # the seed chooses which trajectories validate
    assert [len(s) for s in split(_demos(3), seed=1)] == [2, 1]
    with pytest.raises(DatasetError):
        split(_demos(1))


def test_a_bag_with_several_episodes_is_refused(tmp_path: Path) -> None:
    from flora.bags import BagWriter
    from flora_msgs_py import convert

    path = tmp_path / "two.mcap"
    flows = synthetic.episode(0, steps=4)[0]
    with BagWriter(path) as bag:
        for episode in (1, 2):
            stamp = episode * 10 * synthetic.STEP_NS
            bag.write("/flora/episode_event", "flora_msgs/msg/EpisodeEvent",
                      convert.episode_event_fields(convert.EPISODE_START, episode, stamp), stamp)
            for t, flow in enumerate(flows):
                s = stamp + (t + 1) * synthetic.STEP_NS
                bag.write("/flora/flow", "flora_msgs/msg/FlowState", convert.flow_state_fields(flow, s, episode, t), s)
    with pytest.raises(DatasetError, match=r"two\.mcap: holds 2 episodes"):
        load_demo(path, synthetic.spec())
