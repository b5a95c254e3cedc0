"""The learner's episode time limit: the sim task's own unless configured, long enough for its demos.

A fixed 100-step limit cut every bulb_unscrew episode (scripted demos take ~150 steps) before it
could succeed, in `flora demo` and `bench/rl_sim.py` alike.
"""

from __future__ import annotations

import pytest

from flora.sim import TASKS, SimConfig, episode_time_limit, make_env
from flora.sim.scripted import make_policy, rollout
from flora_nodes.learner import LearnerNodeConfig
from tests.unit.rl.test_rl_sim_bench import load_bench


def test_the_learner_takes_the_sim_tasks_limit_unless_told() -> None:
    assert LearnerNodeConfig(task="bulb_unscrew").episode_limit() == 300
    assert LearnerNodeConfig(task="peg_insert").episode_limit() == 150
    assert LearnerNodeConfig(task="box_open").episode_limit() == 100
    assert LearnerNodeConfig(task="").episode_limit() == 100  # whatever the sim runs, or a real task
    assert LearnerNodeConfig(task="wipe_the_real_table").episode_limit() == 100
    assert LearnerNodeConfig(task="bulb_unscrew", max_episode_steps=40).episode_limit() == 40
    with pytest.raises(ValueError, match="max_episode_steps"):
        LearnerNodeConfig(max_episode_steps=-1)


def test_the_rl_bench_defaults_to_the_tasks_limit() -> None:
    rl_sim = load_bench()
    assert rl_sim.parse_args(["--task", "bulb_unscrew"]).max_episode_steps == 300
    assert rl_sim.parse_args(["--task", "peg_insert", "--max-episode-steps", "80"]).max_episode_steps == 80
    with pytest.raises(SystemExit):
        rl_sim.parse_args(["--task", "box_open", "--max-episode-steps", "0"])


@pytest.mark.parametrize("task", list(TASKS))
def test_a_scripted_demo_succeeds_within_the_limit_the_learner_uses(task: str) -> None:
    env = make_env(task, config=SimConfig(render_rgb=False, render_depth=False))
    try:
        result = rollout(env, make_policy("scripted", env, seed=0), 0, "default")
    finally:
        env.close()
    assert result["success"]
    assert result["steps"] <= episode_time_limit(task), (task, result["steps"])
