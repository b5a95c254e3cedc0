"""Bad input is rejected with a ValueError that names the problem, and the arm keeps holding."""

from __future__ import annotations

import numpy as np
import pytest

from flora.sim import TASKS, VARIANTS, SimConfig, make_env

PHYSICS_ONLY = SimConfig(render_rgb=False, render_depth=False)


@pytest.fixture(scope="module")
def env():
    env = make_env("box_open", config=PHYSICS_ONLY)
    yield env
    env.close()


def test_unknown_task_is_rejected_with_the_known_names():
    with pytest.raises(ValueError, match=r"unknown task 'box_close'.*box_open"):
        make_env("box_close")


def test_unknown_variant_is_rejected_by_make_env_and_by_reset(env):
    with pytest.raises(ValueError, match=r"unknown variant 'position3'.*position2"):
        make_env("peg_insert", "position3", config=PHYSICS_ONLY)
    with pytest.raises(ValueError, match=r"unknown variant 'view2'"):
        env.reset(seed=0, options={"variant": "view2"})
    with pytest.raises(ValueError, match=r"unknown reset options \['camera'\]"):
        env.reset(seed=0, options={"camera": "view1"})


def test_registry_lists_the_tasks_and_variants_of_the_issue():
    assert set(TASKS) == {"box_open", "peg_insert", "bulb_unscrew"}
    assert set(VARIANTS) == {"default", "position1", "position2", "view1", "object1", "object2"}


def test_a_task_that_needs_rotation_refuses_a_translation_only_action_space():
    with pytest.raises(ValueError, match=r"bulb_unscrew.*needs the rotation action"):
        make_env("bulb_unscrew", config=SimConfig(render_rgb=False, render_depth=False, rotation=False))


def test_too_small_images_are_rejected():
    with pytest.raises(ValueError, match="image_size"):
        make_env("box_open", image_size=4, config=PHYSICS_ONLY)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ([0.1, 0.0, 0.0], r"shape \(4,\).*got shape \(3,\)"),
        ([0.1, 0.0, 0.0, 0.0, 0.0], r"shape \(4,\).*got shape \(5,\)"),
        ([[0.1, 0.0, 0.0, 0.0]], r"shape \(4,\).*got shape \(1, 4\)"),
        ([0.1, float("nan"), 0.0, 0.0], r"non-finite entries at indices \[1\]"),
        ([float("inf"), 0.0, 0.0, float("-inf")], r"non-finite entries at indices \[0, 3\]"),
        (["a", "b", "c", "d"], r"must be 4 numbers"),
        (None, r"shape \(4,\).*got shape \(\)"),
        (0.5, r"shape \(4,\).*got shape \(\)"),
    ],
)
def test_malformed_actions_raise_and_change_nothing(env, action, message):
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.5, 0.2, -0.3, -1.0]))
    before = (
        env.data.qpos.copy(),
        env.data.qvel.copy(),
        env.data.ctrl.copy(),
        env.data.time,
        env.controller.target_pos.copy(),
    )
    with pytest.raises(ValueError, match=message):
        env.step(action)
    after = (env.data.qpos, env.data.qvel, env.data.ctrl, env.data.time, env.controller.target_pos)
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(b, a)


def test_after_a_rejected_action_hold_keeps_the_arm_where_it_is(env):
    obs, _ = env.reset(seed=1)
    for _ in range(6):
        obs, *_ = env.step(np.array([0.8, -0.5, -0.6, 1.0]))
    for _ in range(4):  # let the servo lag of the last move settle
        obs, *_ = env.hold()
    with pytest.raises(ValueError):
        env.step([np.nan] * 4)
    start = obs["ee_pos"].copy()
    width = obs["gripper_width"].copy()
    for _ in range(10):
        obs, *_ = env.hold()
    assert np.linalg.norm(obs["ee_pos"] - start) < 1e-3
    np.testing.assert_allclose(obs["gripper_width"], width, atol=1e-3)


def test_out_of_range_actions_are_clipped_not_rejected(env):
    env.reset(seed=2)
    target = env.controller.target_pos.copy()
    env.step(np.array([50.0, 0.0, 0.0, 3.0]))
    moved = env.controller.target_pos - target
    np.testing.assert_allclose(moved, [env.config.limits.max_translation, 0.0, 0.0], atol=1e-9)
