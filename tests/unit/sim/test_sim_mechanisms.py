"""The mechanisms behave as the tasks say: a tight hole, a thread that frees the bulb only after
more than a full turn, a lid whose success is its angle."""

from __future__ import annotations

import math

import pytest

from flora.sim import VARIANTS, SimConfig, make_env

PHYSICS_ONLY = SimConfig(render_rgb=False, render_depth=False)


def _hold(env, steps):
    info = None
    for _ in range(steps):
        _, _, _, _, info = env.hold()
    return info


@pytest.fixture(scope="module")
def peg_env():
    env = make_env("peg_insert", config=PHYSICS_ONLY)
    yield env
    env.close()


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_the_hole_is_four_millimetres_wider_than_the_peg(peg_env, variant):
    peg_env.reset(seed=0, options={"variant": variant})
    task, model = peg_env.task, peg_env.model
    hole_side = 2 * task.hole_half
    assert hole_side - 2 * model.geom("peg").size[0] == pytest.approx(0.004)
    # The walls really leave that opening (the geoms, not just the numbers the task keeps).
    wall = model.geom("peg_wall_px")
    assert wall.pos[0] - wall.size[0] == pytest.approx(task.hole_half)


def _drop_peg(env, offset: float) -> float:
    """Drop the peg upright just above the hole, ``offset`` metres off-centre across a wall."""
    _, info = env.reset(seed=4)
    d, task = env.data, env.task
    fixture = env.model.body("peg_fixture").id
    across = d.xmat[fixture].reshape(3, 3)[:, 0]
    hole = info["ground_truth"]["keypoints"]["hole"]
    q = env.model.jnt_qposadr[env.model.joint("peg_free").id]
    d.qpos[q : q + 3] = hole + offset * across + [0.0, 0.0, task.peg_half + 0.003]
    d.qpos[q + 3 : q + 7] = [1.0, 0.0, 0.0, 0.0]
    d.qvel[:] = 0.0
    info = _hold(env, 10)
    return info["ground_truth"]["state"]["insert_depth_now"], info


def test_a_centred_peg_drops_in_and_an_off_centre_one_jams(peg_env):
    depth, info = _drop_peg(peg_env, 0.0)
    assert depth >= peg_env.task.insert_depth and info["success"]
    depth, info = _drop_peg(peg_env, 0.006)  # 6 mm off: more than the 2 mm each side
    assert depth < 0.005 and not info["success"]


@pytest.fixture(scope="module")
def bulb_env():
    env = make_env("bulb_unscrew", config=PHYSICS_ONLY)
    yield env
    env.close()


def _turn_bulb(env, angle: float):
    env.reset(seed=0)
    q = env.task._q
    env.data.qpos[q["bulb_yaw"]] = angle
    env.data.qpos[q["bulb_z"]] = env.task.thread_pitch * angle / (2 * math.pi)
    return _hold(env, 3)


def test_the_thread_couples_rise_to_turn(bulb_env):
    info = _turn_bulb(bulb_env, math.pi)
    task, q = bulb_env.task, bulb_env.task._q
    assert bulb_env.data.qpos[q["bulb_z"]] == pytest.approx(task.thread_pitch / 2, abs=2e-4)
    assert not info["ground_truth"]["state"]["free"]
    # Held on its axis: no drift sideways, no tilt.
    for name in ("bulb_x", "bulb_y", "bulb_roll", "bulb_pitch"):
        assert abs(bulb_env.data.qpos[q[name]]) < 1e-3, name


def test_the_bulb_is_free_only_after_more_than_one_turn(bulb_env):
    assert bulb_env.task.free_turns > 1.0
    info = _turn_bulb(bulb_env, 2 * math.pi + 0.1)
    assert not info["ground_truth"]["state"]["free"]
    info = _turn_bulb(bulb_env, bulb_env.task.free_angle + 0.05)
    assert info["ground_truth"]["state"]["free"] and info["ground_truth"]["stage_now"] == 2
    # Free means free: it can now leave the socket's axis (it falls onto the socket top).
    assert not info["success"]


def test_a_new_episode_screws_the_bulb_back_in(bulb_env):
    _turn_bulb(bulb_env, bulb_env.task.free_angle + 0.05)
    _, info = bulb_env.reset(seed=1)
    assert not info["ground_truth"]["state"]["free"]
    assert info["ground_truth"]["state"]["turned"] == pytest.approx(0.0, abs=1e-3)


@pytest.fixture(scope="module")
def box_env():
    env = make_env("box_open", config=PHYSICS_ONLY)
    yield env
    env.close()


def test_the_lid_rests_closed_and_success_is_its_angle(box_env):
    _, info = box_env.reset(seed=0)
    info = _hold(box_env, 10)
    assert info["ground_truth"]["state"]["lid_angle"] == pytest.approx(0.0, abs=0.01)
    assert not info["success"]
    q = box_env.model.jnt_qposadr[box_env.model.joint("lid_hinge").id]
    for angle, expected in ((box_env.task.open_angle - 0.1, False), (box_env.task.open_angle + 0.05, True)):
        box_env.data.qpos[q] = angle
        info = _hold(box_env, 5)
        # Hinge friction holds a lid that far open where it was left.
        assert info["ground_truth"]["state"]["lid_angle"] == pytest.approx(angle, abs=0.02)
        assert info["success"] is expected
        assert (info["ground_truth"]["progress"] == 1.0) is expected
