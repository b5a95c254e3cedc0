"""The contract every registered sim task and variant keeps (STYLE.md, "For FLORA-ROS" 4).

Same seed => same trajectory (images included), finite observations that match the declared
space, depth in metres, initial poses randomised per seed (and beyond the training range in the
position variants), and success reachable by the scripted policy.
"""

from __future__ import annotations

import numpy as np
import pytest

from flora.sim import TASKS, VARIANTS, SimConfig, make_env
from flora.sim.scripted import make_policy, rollout

CASES = [(t, v) for t in TASKS for v in VARIANTS]
PHYSICS_ONLY = SimConfig(render_rgb=False, render_depth=False)


@pytest.fixture(scope="module")
def rendered_envs():
    """One rendering env per task; variants are switched with ``reset(options=...)``."""
    envs = {t: make_env(t) for t in TASKS}
    yield envs
    for env in envs.values():
        env.close()


@pytest.fixture(scope="module")
def physics_envs():
    envs = {t: make_env(t, config=PHYSICS_ONLY) for t in TASKS}
    yield envs
    for env in envs.values():
        env.close()


def _trajectory(env, variant: str, seed: int, steps: int) -> list[dict[str, np.ndarray]]:
    policy = make_policy("scripted", env, seed=0)
    obs, info = env.reset(seed=seed, options={"variant": variant})
    out = [obs]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        out.append(obs)
        if terminated or truncated:
            break
    return out


@pytest.mark.parametrize(("task", "variant"), CASES)
def test_same_seed_gives_the_same_trajectory(rendered_envs, task, variant):
    env = rendered_envs[task]
    first = _trajectory(env, variant, seed=11, steps=6)
    second = _trajectory(env, variant, seed=11, steps=6)
    assert len(first) == len(second)
    for a, b in zip(first, second, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{task}/{variant}: {key} differs")


@pytest.mark.parametrize(("task", "variant"), CASES)
def test_observations_are_finite_match_the_space_and_depth_is_metric(rendered_envs, task, variant):
    env = rendered_envs[task]
    policy = make_policy("random", env, seed=3)
    obs, info = env.reset(seed=5, options={"variant": variant})
    for step in range(4):
        assert env.observation_space.contains(obs), f"step {step}: {[(k, v.dtype, v.shape) for k, v in obs.items()]}"
        for key, value in obs.items():
            assert np.all(np.isfinite(value)), key
        depth = obs["depth"]
        # The camera is ~0.9 m from the workspace, the floor ~1.5-2.5 m away: metres, not z-buffer.
        assert depth.min() > 0.2
        assert 0.5 < float(np.median(depth)) < 2.0
        assert obs["rgb"].dtype == np.uint8 and obs["rgb"].std() > 10  # an image, not a blank
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        assert reward in (0.0, 1.0)
        assert isinstance(terminated, bool) and isinstance(truncated, bool)


@pytest.mark.parametrize("task", list(TASKS))
def test_initial_object_poses_are_randomised_per_seed(physics_envs, task):
    env = physics_envs[task]
    layouts = []
    for seed in range(4):
        _, info = env.reset(seed=seed, options={"variant": "default"})
        layouts.append(np.concatenate(list(info["ground_truth"]["layout"].values())))
    for i in range(len(layouts)):
        for j in range(i):
            assert np.linalg.norm(layouts[i] - layouts[j]) > 0.005, (i, j)


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("variant", ["default", "position1", "position2"])
def test_position_variants_place_objects_beyond_the_training_range(physics_envs, task, variant):
    env = physics_envs[task]
    shift = VARIANTS[variant].position_shift
    for seed in range(5):
        _, info = env.reset(seed=seed, options={"variant": variant})
        for name, xy in info["ground_truth"]["layout"].items():
            center, half = (np.asarray(a) for a in env.task.training_ranges[name])
            outside = np.abs(xy - center) - half  # per axis, > 0 beyond the edge
            if shift == 0:
                assert np.all(outside <= 1e-9), (name, xy)
            else:
                assert np.all(outside >= shift - 1e-9) and np.all(outside <= shift + 0.01 + 1e-9), (name, xy)


@pytest.mark.parametrize(("task", "variant"), CASES)
def test_scripted_policy_reaches_success(physics_envs, task, variant):
    env = physics_envs[task]
    policy = make_policy("scripted", env, seed=0)
    for seed in (0, 1):
        result = rollout(env, policy, seed, variant)
        assert result["success"], f"{task}/{variant} seed {seed}: {result}"
        assert result["progress"] == 1.0


@pytest.mark.filterwarnings("ignore:.*not having a spec")  # built by make_env, not gymnasium.make
@pytest.mark.parametrize("task", list(TASKS))
def test_gymnasium_env_checker_accepts_the_env(task):
    from gymnasium.utils.env_checker import check_env

    env = make_env(task, image_size=48)
    try:
        check_env(env, skip_render_check=False)
    finally:
        env.close()


@pytest.mark.parametrize("task", ["box_open", "peg_insert"])
def test_translation_tasks_also_take_the_rotation_action_layout(task):
    env = make_env(task, config=SimConfig(render_rgb=False, render_depth=False, rotation=True))
    assert env.action_space.shape == (7,)
    assert rollout(env, make_policy("scripted", env, seed=0), seed=2)["success"]
    env.close()
