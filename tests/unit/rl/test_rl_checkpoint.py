"""Run directories: bit-identical resume, never overwriting, clear config mismatches, crash-safe writes."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch
from rl_helpers import PointMass, small_config

from flora.rl.checkpoint import (
    ConfigMismatchError,
    RunExistsError,
    latest_checkpoint,
    open_run,
    save_checkpoint,
)
from flora.rl.demos import DemoEpisode, demo_buffer
from flora.rl.learner import RLPDLearner


def _demos(env: PointMass, n: int = 2) -> list[DemoEpisode]:
    episodes = []
    for seed in range(n):
        obs, _ = env.reset(seed=100 + seed)
        observations, actions, rewards = [obs], [], []
        done = False
        while not done:
            action = env.expert(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            observations.append(obs)
            actions.append(action)
            rewards.append(reward)
            done = terminated or truncated
        episodes.append(DemoEpisode(np.array(observations), np.array(actions), np.array(rewards), terminated))
    return episodes


def _drive(learner: RLPDLearner, env: PointMass, obs: np.ndarray, steps: int) -> tuple[list, np.ndarray]:
    """``steps`` env steps with a learner step after each; returns what happened and the last observation."""
    trace = []
    for _ in range(steps):
        action = learner.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        learner.observe(obs, action, reward, next_obs, terminated, truncated)
        metrics = learner.train_step()
        trace.append((action.tobytes(), None if metrics is None else tuple(sorted(metrics.items()))))
        obs = env.reset(seed=learner.env_steps)[0] if terminated or truncated else next_obs
    return trace, obs


def test_resume_continues_bit_identically(tmp_path) -> None:
    env = PointMass()
    config = small_config(random_steps=5)
    learner = open_run(tmp_path / "run", 2, 2, config, resume=False, demo_buffer=demo_buffer(_demos(env)))
    obs, _ = env.reset(seed=0)
    _, obs = _drive(learner, env, obs, 40)
    assert learner.agent.num_critic_updates > 0
    save_checkpoint(tmp_path / "run", learner)
    env_copy, obs_copy = copy.deepcopy(env), obs.copy()
    expected, _ = _drive(learner, env, obs, 25)

    resumed = open_run(tmp_path / "run", 2, 2, config, resume=True)  # no demo buffer given: it is in the checkpoint
    assert resumed.env_steps == 40 and resumed.demo is not None and len(resumed.demo) == len(learner.demo)
    got, _ = _drive(resumed, env_copy, obs_copy, 25)
    assert got == expected
    for a, b in zip(learner.agent.critic.parameters(), resumed.agent.critic.parameters(), strict=True):
        assert torch.equal(a, b)
    assert resumed.agent.num_actor_updates == learner.agent.num_actor_updates


def test_a_new_run_never_overwrites_an_existing_one(tmp_path) -> None:
    run = tmp_path / "run"
    learner = open_run(run, 2, 2, small_config(), resume=False)
    learner.observe(np.zeros(2), np.zeros(2), 0.0, np.zeros(2), False)
    saved = save_checkpoint(run, learner)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(RunExistsError, match="resume=True"):
        open_run(run, 2, 2, small_config(), resume=False)
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    assert latest_checkpoint(run) == saved

    fresh = tmp_path / "created-only"  # a run.json without checkpoints is a run too
    open_run(fresh, 2, 2, small_config(), resume=False)
    with pytest.raises(RunExistsError):
        open_run(fresh, 2, 2, small_config(), resume=False)


def test_resume_reports_every_config_difference(tmp_path) -> None:
    run = tmp_path / "run"
    save_checkpoint(run, open_run(run, 2, 2, small_config(), resume=False))
    with pytest.raises(ConfigMismatchError) as err:
        open_run(run, 2, 2, small_config(gamma=0.9, num_critics=6), resume=True)
    message = str(err.value)
    assert "gamma: saved 0.99, given 0.9" in message and "num_critics: saved 4, given 6" in message
    with pytest.raises(ConfigMismatchError, match="obs_dim/act_dim"):
        open_run(run, 3, 2, small_config(), resume=True)
    # runtime-only fields may change: threads and device do not change what is learned
    open_run(run, 2, 2, small_config(num_threads=2, device="cpu"), resume=True)


def test_resume_into_an_empty_directory_starts_fresh(tmp_path) -> None:
    learner = open_run(tmp_path / "new", 2, 2, small_config(), resume=True)
    assert learner.env_steps == 0 and (tmp_path / "new" / "run.json").is_file()
    saved = json.loads((tmp_path / "new" / "run.json").read_text())
    assert saved["config"]["num_critics"] == 4


def test_interrupted_saves_leave_the_last_complete_checkpoint(tmp_path) -> None:
    run = tmp_path / "run"
    learner = open_run(run, 2, 2, small_config(), resume=False)
    for step in range(4):
        learner.observe(np.zeros(2), np.zeros(2), float(step), np.zeros(2), False)
        save_checkpoint(run, learner, keep_last=2)
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert names == ["LATEST", "step_000000000003", "step_000000000004"]

    # a crash mid-save: a temporary directory and a LATEST naming a checkpoint that never completed
    (run / "checkpoints" / ".tmp-step_000000000005-123").mkdir()
    (run / "checkpoints" / "LATEST").write_text("step_000000000005\n")
    assert latest_checkpoint(run).name == "step_000000000004"
    resumed = open_run(run, 2, 2, small_config(), resume=True)
    assert resumed.env_steps == 4 and len(resumed.online) == 4
    assert not list((run / "checkpoints").glob(".tmp-*"))

    save_checkpoint(run, resumed)  # same step again replaces it in place
    assert latest_checkpoint(run).name == "step_000000000004"
