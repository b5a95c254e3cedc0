"""bench/rl_sim.py's loop: the three rewards relabel the same demo transitions, and a tiny run trains and evaluates.

Real parts throughout (MuJoCo sim, Flow-Generator, a real artifact, RLPD); only sizes are tiny.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from flora.artifact import RewardArtifact
from flora.cli import main as flora_main
from flora.flow.roi import RoiSpec
from flora.potential import ParameterSpec, PotentialProgram
from flora.rl.config import RLPDConfig
from flora.rl.demo_bags import demo_episodes, read_demo_bags
from flora.shaping import shape_trajectory

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[3]
REACH = """
def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "handle")
    return progress(d, distance(o_0, "gripper", "handle"), theta["goal"]), 0
"""


def load_bench():
    spec = importlib.util.spec_from_file_location("rl_sim_bench", ROOT / "bench" / "rl_sim.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("rl_sim")
    roi = tmp / "box_open.roi.yaml"
    assert flora_main(["roi", "from-sim", "--task", "box_open", "--out", str(roi)]) == 0
    demos = tmp / "demos"
    assert flora_main(["sim", "record", "--task", "box_open", "--episodes", "1", "--out", str(demos)]) == 0
    program = PotentialProgram("reach_handle", REACH, (ParameterSpec("goal", 0.0, 0.1, 0.02),))
    bags = sorted(demos.glob("*.mcap"))
    artifact = RewardArtifact(program=program, theta={"goal": 0.02}, gamma=0.99, num_milestones=3, phi_max=1.0,
                              bonuses=0.1, roi_spec={"names": ["gripper", "handle", "box"]},
                              provenance={"bags": [str(b) for b in bags]})
    artifact.save(tmp / "reward.yaml")
    records = read_demo_bags(bags, artifact, "box_open", str(roi), ["gripper", "handle", "box"], 0.02, 0.25, False)
    return {"tmp": tmp, "roi": roi, "artifact": artifact, "bags": bags, "records": records, "bench": load_bench()}


def test_the_three_rewards_relabel_the_same_transitions(setup: dict) -> None:
    bench, artifact, (record,) = setup["bench"], setup["artifact"], setup["records"]
    assert record.terminated  # the scripted demo succeeds: its last transition ends the task
    shaping = artifact.shaping_config()
    episodes = {kind: bench.relabel(record, kind, shaping) for kind in bench.REWARDS}
    for episode in episodes.values():
        np.testing.assert_array_equal(episode.observations, record.observations)
        np.testing.assert_allclose(episode.actions, record.actions, rtol=1e-6)  # stored as float32
        assert episode.terminated
    # flora: exactly what the learner node's demo buffer holds
    (node_episode,) = demo_episodes(setup["bags"], artifact, "box_open", str(setup["roi"]),
                                    ["gripper", "handle", "box"], 0.02, 0.25, False)
    np.testing.assert_allclose(episodes["flora"].rewards, node_episode.rewards, rtol=1e-6)
    # sparse: 1 on the success step only
    sparse = episodes["sparse"].rewards
    assert sparse[-1] == 1.0 and np.all(sparse[:-1] == 0.0)
    # dense: the same PBRS-MS over the ground-truth progress
    expected = shape_trajectory(shaping, record.oracle_progress * shaping.phi_max, record.successes[1:].astype(float),
                                terminal_last=True)["reward"]
    np.testing.assert_allclose(episodes["dense"].rewards, expected, rtol=1e-6)
    assert not np.allclose(episodes["dense"].rewards, sparse)


@pytest.mark.parametrize("kind", ["flora", "dense"])
def test_a_tiny_run_trains_and_evaluates(setup: dict, kind: str) -> None:
    bench = setup["bench"]
    args = argparse.Namespace(task="box_open", variant="default", env_steps=40, eval_every=20, eval_episodes=2,
                              curve_episodes=1, seed=0, image_size=224, max_episode_steps=15, quiet=True)
    config = RLPDConfig(hidden_dims=(32, 32), num_critics=2, critic_subset=2, batch_size=16, learning_starts=8, seed=0)
    result = bench.train(kind, setup["records"], setup["artifact"], RoiSpec.load(setup["roi"]), args, config)
    assert result.final["env_steps"] == 40 and result.final["episodes"] + len(result.final["skipped_seeds"]) == 2
    assert result.critic_updates == 2 * (40 - 8 + 1) and result.actor_updates == 40 - 8 + 1  # UTD 2 from step 8
    assert [p["env_steps"] for p in result.curve][-1] == 40 and len(result.curve) >= 2  # intermediate + final
    assert result.curve[0]["episodes"] + len(result.curve[0]["skipped_seeds"]) == 1
    per_episode = result.final["per_episode"]  # which evaluation seeds failed, and how far they got
    assert len(per_episode) == result.final["episodes"]
    assert sum(e["success"] for e in per_episode) == result.final["successes"]
    assert all(0 < e["steps"] <= 15 and 0.0 <= e["max_progress"] <= 1.0 for e in per_episode)
    assert sum(e["steps"] for e in result.episodes) <= 40 and all(e["steps"] <= 15 for e in result.episodes)
    assert all(np.isfinite(v) for v in result.last_metrics.values()) and result.timings_s["update"] > 0


def test_the_command_line_writes_the_table_json_and_plot(setup: dict, capsys: pytest.CaptureFixture) -> None:
    import json

    tmp = setup["tmp"]  # the RoI spec is already there under the name the bench caches it by
    out = tmp / "result.json"
    assert setup["bench"].main(["--task", "box_open", "--env-steps", "12", "--rewards", "sparse", "--eval-every", "6",
                                "--eval-episodes", "1", "--max-episode-steps", "6", "--artifact",
                                str(tmp / "reward.yaml"), "--cache", str(tmp), "--out", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert not data["partial"] and data["utd_ratio"] == RLPDConfig().utd_ratio and data["env_steps"] == 12
    run = data["results"]["sparse"]
    assert run["final"]["env_steps"] == 12 and [p["env_steps"] for p in run["curve"]] == [6, 12]
    assert out.with_suffix(".png").is_file() and "sparse" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        setup["bench"].parse_args(["--rewards", "flora,shaped"])


def test_a_demo_whose_flow_fails_is_skipped(setup: dict, caplog: pytest.LogCaptureFixture) -> None:
    # A truncated copy of the demo cannot give a flow: skipped with a warning naming it, the good one kept;
    # with no usable bag left it is an error.
    broken = setup["tmp"] / "broken.mcap"
    data = setup["bags"][0].read_bytes()
    broken.write_bytes(data[: len(data) // 50])
    args = (setup["artifact"], "box_open", str(setup["roi"]), ["gripper", "handle", "box"], 0.02, 0.25, False)
    with caplog.at_level("WARNING"):
        records = read_demo_bags([broken, *setup["bags"]], *args)
    assert [r.bag for r in records] == setup["bags"]
    assert "broken.mcap" in caplog.text
    with pytest.raises(ValueError, match="none of the 1 demo bags"):
        read_demo_bags([broken], *args)


def test_a_run_whose_flow_never_starts_stops_and_says_why(setup: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    bench = setup["bench"]
    monkeypatch.setattr(bench, "MAX_FAILED_STARTS_IN_A_ROW", 2)
    spec = RoiSpec.load(setup["roi"])
    # A reference no frame of the task resembles (colours inverted): every episode's relocation fails.
    unlike = dataclasses.replace(spec, reference_image=255 - np.asarray(spec.reference_image))
    args = argparse.Namespace(task="box_open", variant="default", env_steps=10, eval_every=0, eval_episodes=1,
                              curve_episodes=1, seed=0, image_size=224, max_episode_steps=5, quiet=True)
    config = RLPDConfig(hidden_dims=(32, 32), num_critics=2, critic_subset=2, batch_size=16, learning_starts=8, seed=0)
    with pytest.raises(RuntimeError, match=r"could not start on 2 episodes in a row .*RelocationError"):
        bench.train("sparse", setup["records"], setup["artifact"], unlike, args, config)


def test_with_a_success_classifier_the_demos_end_where_it_declares(setup: dict) -> None:
    from flora.learning.success_classifier import SuccessClassifierConfig, frames_from_bags, train_success_classifier

    bench, (record,) = setup["bench"], setup["records"]
    model = train_success_classifier(frames_from_bags(setup["bags"], 2),
                                     SuccessClassifierConfig(size=32, width=8, iterations=150, batch=16))
    first = model.report["demos"][0]["declared"]
    assert first is not None and first > 0
    classified = bench.as_classified(record, model)
    assert len(classified.successes) == first + 1 and classified.successes[-1] and classified.successes.sum() == 1
    assert classified.terminated and len(classified.actions) == first
    np.testing.assert_array_equal(classified.observations, record.observations[: first + 1])
    assert bench.relabel(classified, "sparse", setup["artifact"].shaping_config()).rewards[-1] == 1.0
    # A tiny run whose R comes from the classifier's score of each rendered frame.
    args = argparse.Namespace(task="box_open", variant="default", env_steps=20, eval_every=0, eval_episodes=1,
                              curve_episodes=1, seed=0, image_size=224, max_episode_steps=10, quiet=True)
    config = RLPDConfig(hidden_dims=(32, 32), num_critics=2, critic_subset=2, batch_size=16, learning_starts=8, seed=0)
    result = bench.train("sparse", [classified], setup["artifact"], RoiSpec.load(setup["roi"]), args, config,
                         classifier=model)
    assert result.final["env_steps"] == 20
    # It never declares: the whole demo, cut by its end, not terminal; it declares on frame 0: left out.
    model.scores = lambda frames: np.zeros(len(frames))
    never = bench.as_classified(record, model)
    assert not never.terminated and len(never.actions) == len(record.actions)
    # success_frames: over the threshold that many frames in a row (the success node's classifier_frames).
    model.scores = lambda frames: (np.arange(len(frames)) % 3 != 0).astype(float)  # 0, 1, 1, 0, 1, 1, …
    assert len(bench.as_classified(record, model).successes) == 2
    assert len(bench.as_classified(record, model, success_frames=2).successes) == 3
    assert not bench.as_classified(record, model, success_frames=3).terminated
    model.scores = lambda frames: np.ones(len(frames))
    assert bench.as_classified(record, model) is None
    # --confirm-success: a classifier that declares everywhere is believed only where the program's
    # stage is the last; the demo is cut at the first such frame.
    import dataclasses

    final = setup["artifact"].num_milestones - 1
    assert record.stages is not None and len(record.stages) == len(record.successes)
    assert bench.as_classified(record, model, final).terminated is False  # this program never leaves stage 0
    first_final = len(record.successes) - 4
    staged = dataclasses.replace(record, stages=np.where(np.arange(len(record.successes)) >= first_final, final, 1))
    confirmed = bench.as_classified(staged, model, final)
    assert len(confirmed.successes) == first_final + 1 and confirmed.terminated and confirmed.successes.sum() == 1
    np.testing.assert_array_equal(confirmed.stages, staged.stages[: first_final + 1])


def test_the_trace_has_a_row_per_frame_with_the_reward_and_the_truth(setup: dict) -> None:
    import json

    tmp = setup["tmp"]
    trace = tmp / "trace.jsonl"
    assert setup["bench"].main(["--task", "box_open", "--env-steps", "8", "--rewards", "flora", "--eval-every", "0",
                                "--eval-episodes", "1", "--max-episode-steps", "4", "--artifact",
                                str(tmp / "reward.yaml"), "--cache", str(tmp), "--out", str(tmp / "traced.json"),
                                "--trace", str(trace), "--quiet"]) == 0
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    train = [r for r in rows if r["phase"] == "train"]
    evaluation = [r for r in rows if r["phase"] == "eval"]
    # 8 training steps in episodes of at most 4 (each with its first frame), one evaluation episode of at most 4
    assert len(train) - sum(r["t"] == 0 for r in train) == 8
    assert 2 <= len(evaluation) <= 5 and evaluation[0]["t"] == 0
    data = json.loads((tmp / "traced.json").read_text())
    returns = {}
    for r in train:
        returns[r["seed"]] = returns.get(r["seed"], 0.0) + r["reward"]
    recorded = {e["seed"]: e["return"] for e in data["results"]["flora"]["train_episodes"]}
    assert recorded and all(abs(returns[s] - v) < 1e-3 for s, v in recorded.items())
    row = train[1]
    assert set(row["centres"]) == {"gripper", "handle", "box"} and 0.0 <= row["visible"]["handle"] <= 1.0
    assert {"potential", "stage", "milestone", "signal", "gt_progress", "gt_stage", "keypoints"} <= set(row)
    assert row["score"] is None and row["signal"] == row["success"]  # R from the sim: its flag is the signal
    assert train[0]["action"] is None and len(row["action"]) == 4 and all(-1 <= a <= 1 for a in row["action"])
    # bench/rl_trace.py reads it back: one line per episode, its return the one the bench recorded
    spec = importlib.util.spec_from_file_location("rl_trace_bench", ROOT / "bench" / "rl_trace.py")
    rl_trace = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rl_trace)
    summaries = [rl_trace.summarise(e) for e in rl_trace.episodes(trace)]
    assert len(summaries) == sum(r["t"] == 0 for r in rows)
    for s in summaries:
        if s["phase"] == "train" and s["seed"] in recorded:
            assert abs(s["return"] - recorded[s["seed"]]) < 1e-3
        assert set(s["moved"]) == {"gripper", "handle", "box"} and s["moved"]["handle"][1] is not None
    assert rl_trace.main([str(trace), "--phase", "eval"]) == 0
