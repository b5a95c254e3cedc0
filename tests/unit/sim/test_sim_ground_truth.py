"""Ground truth for benchmarks: progress in [0, 1], stages that only move forward on scripted
runs, keypoints that are where the bodies are, and the three demo sets (scripted, partial
success, random) telling themselves apart. None of it leaks into the observation."""

from __future__ import annotations

import numpy as np
import pytest

from flora.sim import TASKS, SimConfig, make_env
from flora.sim.scripted import RandomPolicy, ScriptedPolicy, make_policy, rollout
from flora.sim.task import GRIPPER_KEYPOINTS

PHYSICS_ONLY = SimConfig(render_rgb=False, render_depth=False)


@pytest.fixture(scope="module")
def envs():
    envs = {t: make_env(t, config=PHYSICS_ONLY) for t in TASKS}
    yield envs
    for env in envs.values():
        env.close()


@pytest.mark.parametrize("task", list(TASKS))
def test_scripted_run_progress_and_stages(envs, task):
    env = envs[task]
    policy = make_policy("scripted", env, seed=0)
    result = rollout(env, policy, seed=3, record=True)
    progress = np.array(result["progress_trace"])
    stages = np.array(result["stage_trace"])
    policy_stages = np.array(result["policy_stage_trace"])
    final = len(env.task.stage_names) - 1

    assert result["success"]
    assert np.all((progress >= 0.0) & (progress <= 1.0))
    assert progress[-1] == 1.0 and np.all(progress[:-1] < 1.0)  # 1 exactly at success
    assert progress[-1] - progress[0] > 0.8
    assert np.all(np.diff(stages) >= 0) and stages[0] == 0 and stages[-1] == final
    assert set(range(final + 1)) <= set(stages.tolist()), "every stage is visited"
    # The policy's own stage (for the action it took) is monotone and reaches the last subtask.
    assert np.all(np.diff(policy_stages) >= 0) and policy_stages[0] == 0
    assert policy_stages[-1] >= final - 1


@pytest.mark.parametrize("task", list(TASKS))
def test_keypoints_are_named_finite_and_attached_to_their_bodies(envs, task):
    env = envs[task]
    obs, info = env.reset(seed=0)
    kp = info["ground_truth"]["keypoints"]
    assert set(kp) == set(GRIPPER_KEYPOINTS) | set(env.task.object_keypoints)
    for name, xyz in kp.items():
        assert xyz.shape == (3,) and np.all(np.isfinite(xyz)), name
    np.testing.assert_allclose(kp["tcp"], obs["ee_pos"], atol=1e-6)
    # Fingertips straddle the TCP, below it (the gripper points down at home), 8 cm apart open.
    tips = kp["left_fingertip"], kp["right_fingertip"]
    assert all(t[2] < kp["tcp"][2] for t in tips)
    assert 0.06 < np.linalg.norm(tips[0] - tips[1]) < 0.11
    for name in env.task.object_keypoints:
        assert kp[name][2] >= -0.005, f"{name} under the table"


@pytest.mark.parametrize("task", list(TASKS))
def test_ground_truth_is_not_in_the_observation(envs, task):
    env = envs[task]
    obs, info = env.reset(seed=0)
    assert set(obs) == {"ee_pos", "ee_quat", "gripper_width", "joint_pos"}
    assert set(info["ground_truth"]) == {"keypoints", "progress", "stage", "stage_now", "stage_name", "layout", "state"}


@pytest.mark.parametrize("task", list(TASKS))
def test_random_and_partial_success_policies_fail_with_partial_progress(envs, task):
    env = envs[task]
    random_runs = [rollout(env, RandomPolicy(env, seed=s), seed=s) for s in range(2)]
    partial_runs = [rollout(env, make_policy("partial", env, seed=s), seed=s) for s in range(3)]
    assert not any(r["success"] for r in random_runs)
    assert all(0.0 <= r["progress"] < 1.0 for r in random_runs)
    # D_PS: the trajectories started the task (got past the first stage) and did not finish it.
    assert not any(r["success"] for r in partial_runs)
    assert any(r["stage"] >= 1 for r in partial_runs)


def test_a_scripted_policy_refuses_another_tasks_env(envs):
    with pytest.raises(ValueError, match="drives 'peg_insert'"):
        type(make_policy("scripted", envs["peg_insert"]))(envs["box_open"])
    with pytest.raises(ValueError, match="unknown policy kind"):
        make_policy("expert", envs["box_open"])
    assert issubclass(type(make_policy("scripted", envs["box_open"])), ScriptedPolicy)
