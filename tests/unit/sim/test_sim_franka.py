"""The simulated Panda: the package's model, gravity compensation, and the Cartesian controller."""

from __future__ import annotations

import os

import numpy as np
import pytest

import flora.sim
from flora.sim import SimConfig, make_env
from flora.sim.franka import panda_asset_dir


@pytest.fixture(scope="module")
def env():
    env = make_env("bulb_unscrew", config=SimConfig(render_rgb=False, render_depth=False))
    yield env
    env.close()


def _settle(env, steps=6):
    obs = None
    for _ in range(steps):
        obs, *_ = env.hold()
    return obs


def test_the_panda_comes_from_the_installed_package_not_the_repo(env):
    assert "gymnasium_robotics" in panda_asset_dir() and "site-packages" in panda_asset_dir()
    sim_dir = os.path.dirname(flora.sim.__file__)
    assert not [f for _, _, files in os.walk(sim_dir) for f in files if f.endswith((".stl", ".obj", ".msh"))]
    assert env.model.nmesh >= 10
    # Gravity compensation on every arm body (what keeps the servos from sagging).
    link_ids = [env.model.body(f"panda0_link{i}").id for i in range(8)]
    assert np.all(env.model.body_gravcomp[link_ids] == 1.0)


def test_the_arm_holds_still_under_gravity(env):
    obs, _ = env.reset(seed=0)
    start = obs["ee_pos"].copy()
    obs = _settle(env, 20)
    assert np.linalg.norm(obs["ee_pos"] - start) < 5e-4


def test_translation_actions_move_the_tcp_by_the_scaled_delta(env):
    obs, _ = env.reset(seed=0)
    start = obs["ee_pos"].copy()
    step = env.config.limits.max_translation
    for _ in range(5):
        obs, *_ = env.step(np.array([1.0, -0.5, -0.5, 0.0, 0.0, 0.0, -1.0]))
    obs = _settle(env)
    np.testing.assert_allclose(obs["ee_pos"] - start, [5 * step, -2.5 * step, -2.5 * step], atol=2e-3)


def test_rotation_actions_turn_the_gripper_about_the_vertical(env):
    env.reset(seed=0)
    start = env.controller.tcp_pose(env.data)[1]
    for _ in range(4):
        env.step(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]))
    _settle(env)
    rot = env.controller.tcp_pose(env.data)[1]
    relative = rot @ start.T
    angle = np.arctan2(relative[1, 0], relative[0, 0])
    assert angle == pytest.approx(4 * env.config.limits.max_rotation, abs=0.03)
    assert rot[2, 2] == pytest.approx(-1.0, abs=0.01)  # still pointing down


def test_the_target_stays_in_the_workspace(env):
    env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]))
    low = env.config.limits.workspace_low
    assert env.controller.target_pos[2] == pytest.approx(low[2])
    assert obs["ee_pos"][2] > low[2] - 0.005


def test_gripper_command_sets_the_finger_opening(env):
    env.reset(seed=0)
    for _ in range(8):
        obs, *_ = env.step(np.array([0.0] * 6 + [1.0]))
    assert obs["gripper_width"][0] < 0.003
    for _ in range(8):
        obs, *_ = env.step(np.array([0.0] * 6 + [-1.0]))
    assert obs["gripper_width"][0] == pytest.approx(0.08, abs=0.002)


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, -1.0, 0.0), (0.9, -0.4, 1.0)])
def test_pushing_past_the_arms_reach_moves_the_hand_boundedly_and_keeps_it_in_the_workspace(direction):
    # An exploring policy drives the target past what the arm can reach; the elbow then straightens
    # and the IK used to swing joints across their whole range in one step (5.8 rad), flinging the
    # hand 20 cm a frame and out of the workspace (RLPD on box_open, session 16).
    env = make_env("box_open", config=SimConfig(render_rgb=False, render_depth=False))
    try:
        limits = env.config.limits
        obs, _ = env.reset(seed=0)
        rng = np.random.default_rng(0)
        previous_pos, previous_q = obs["ee_pos"].copy(), env.controller.q_des.copy()
        for _ in range(80):
            action = np.clip(np.concatenate([direction + rng.normal(0.0, 0.3, 3), [-1.0]]), -1.0, 1.0)
            obs, *_ = env.step(action)
            q = env.controller.q_des
            assert np.all(np.abs(q - previous_q) <= np.asarray(limits.max_joint_step) + 1e-9)
            assert np.linalg.norm(obs["ee_pos"] - previous_pos) < 0.1
            assert np.all(obs["ee_pos"] > np.asarray(limits.workspace_low) - 0.03)
            assert np.all(obs["ee_pos"] < np.asarray(limits.workspace_high) + 0.03)
            previous_pos, previous_q = obs["ee_pos"].copy(), q.copy()
    finally:
        env.close()
