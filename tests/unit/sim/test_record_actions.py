"""Recorded demo actions replay through the bridge: the action a bag stores is the one that makes the
arm move as it did in the demo when sent through ``SafetyFilter`` + ``SimArmDriver`` (the online path).

Control: the env's own delta (action × max_translation) sent the same way falls behind by centimetres,
so the check has the power to fail.
"""

from __future__ import annotations

import numpy as np
import pytest

from flora.robot.safety import SafetyFilter
from flora.robot.sim_driver import SimArmDriver
from flora.sim import make_env
from flora.sim.record import executed_action
from flora.sim.scripted import make_policy

SEED = 3
STEPS = 40  # the reach and the grasp: before contact, where replay must be exact


def demo(task: str) -> tuple[list[tuple[np.ndarray, float]], list[tuple[np.ndarray, float]], np.ndarray]:
    """A scripted run: recorded actions, the env's own deltas, and the TCP path."""
    env = make_env(task, image_size=32)
    policy = make_policy("scripted", env, seed=SEED)
    obs, info = env.reset(seed=SEED)
    recorded, raw, path = [], [], [obs["ee_pos"].copy()]
    limits = env.config.limits
    for _ in range(STEPS):
        action = policy.act(obs, info)
        before = obs
        obs, _, terminated, truncated, info = env.step(action)
        recorded.append(executed_action(env, before, action))
        delta = np.clip(action[:3], -1, 1) * limits.max_translation
        if env.rotation:
            delta = np.concatenate([delta, np.clip(action[3:6], -1, 1) * limits.max_rotation])
        raw.append((delta, recorded[-1][1]))
        path.append(obs["ee_pos"].copy())
        if terminated or truncated:
            break
    env.close()
    return recorded, raw, np.array(path)


def replay(task: str, actions: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """The same seed driven the way the graph drives it: bridge filter on the measured pose, then the driver."""
    driver = SimArmDriver(make_env(task, image_size=32))
    bridge = SafetyFilter()
    step = driver.reset(SEED)
    path = [step.obs["ee_pos"].copy()]
    for i, (delta, gripper) in enumerate(actions):
        command = bridge.act(delta, gripper, driver.measured(), now=0.1 * i, rate_limited=False)
        driver.set_gripper(command.gripper)
        driver.set_target(command.target.position, command.target.quaternion)
        step = driver.step()
        path.append(step.obs["ee_pos"].copy())
    driver.env.close()
    return np.array(path)


@pytest.mark.parametrize("task", ["box_open", "bulb_unscrew"])
def test_recorded_actions_reproduce_the_demo_through_the_bridge(task):
    recorded, raw, path = demo(task)
    replayed = replay(task, recorded)
    error = np.linalg.norm(replayed - path, axis=1).max()
    assert error < 0.003, f"replaying the recorded actions strays {error * 100:.2f} cm from the demo"
    naive = np.linalg.norm(replay(task, raw) - path, axis=1).max()
    assert naive > 3 * max(error, 0.002), f"control: the env's own deltas stray only {naive * 100:.2f} cm"


def test_recorded_bags_say_what_their_actions_are(tmp_path):
    from flora.bags import BagReader
    from flora.sim.record import ACTIONS_FORMAT, record_episode

    env = make_env("box_open", image_size=32)
    path = tmp_path / "demo.mcap"
    record_episode(env, make_policy("scripted", env, seed=SEED), path, SEED, 0, "scripted")
    env.close()
    assert BagReader(path).metadata()["flora.episode"]["actions"] == ACTIONS_FORMAT
