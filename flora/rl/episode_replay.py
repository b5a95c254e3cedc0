"""Replay a learner's episode in the sim: its seed and actions through the bridge's safety filter into the
sim arm, the rendered frames through a Flow-Generator — what the lockstep graph did, without the learner.

Actions are the learner's ([-1, 1] per entry, scaled by :func:`flora.rl.actions.to_physical`), as
``bench/rl_sim.py --trace`` writes them. Used to see what a policy's motion did to the flow
(``bench/flow_under_exploration.py``) and to keep such an episode as a test.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flora.flow.generator import FlowConfig, FlowGenerator
from flora.flow.motion_flow import MotionFlow
from flora.flow.roi import RoiSpec
from flora.rl.actions import ROTATION_SCALE, TRANSLATION_SCALE, to_physical

STEP_NS = 100_000_000  # 10 Hz, the sim's control rate


@dataclass
class ReplayedEpisode:
    flows: list[MotionFlow]  # one per frame, the first frame's included
    keypoints: list[dict[str, np.ndarray]]  # the sim's true keypoints per frame (world frame)
    success: bool


def step_arm(driver, bridge, action: Sequence[float] | np.ndarray, now_s: float,
             translation_scale: float = TRANSLATION_SCALE, rotation_scale: float = ROTATION_SCALE):
    """One learner action ([-1, 1]) through the bridge's safety filter into the sim arm's driver, and one
    control step (lockstep: no rate limit). ``bench/rl_sim.py`` and :func:`replay_episode` both act this way,
    so a replay moves the arm as the run did."""
    delta, gripper = to_physical(np.asarray(action, float), translation_scale, rotation_scale,
                                 bool(driver.env.rotation))
    command = bridge.act(delta, gripper, driver.measured(), now=now_s, rate_limited=False)
    driver.set_gripper(command.gripper)
    driver.set_target(command.target.position, command.target.quaternion)
    return driver.step()


def replay_episode(task: str, variant: str, seed: int, actions: Sequence[Sequence[float]], spec: RoiSpec,
                   config: FlowConfig | None = None, image_size: int = 224) -> ReplayedEpisode:
    """The flows and true keypoints of ``actions`` from the sim's ``seed``; stops early on success."""
    from flora.robot.safety import BridgeLimits, SafetyFilter
    from flora.robot.sim_driver import SimArmDriver
    from flora.sim import make_env

    env = make_env(task, variant, image_size=image_size)
    try:
        driver, bridge = SimArmDriver(env), SafetyFilter(BridgeLimits())
        step = driver.reset(seed=seed)
        generator = FlowGenerator(spec, config or FlowConfig())
        flows = [generator.start(step.obs["rgb"], step.obs["depth"], env.camera_intrinsics(), STEP_NS)]
        keypoints = [step.info["ground_truth"]["keypoints"]]
        success = bool(step.info["success"])
        for t, action in enumerate(actions, start=1):
            if success:
                break
            step = step_arm(driver, bridge, action, now_s=t * STEP_NS / 1e9)
            flows.append(generator.step(step.obs["rgb"], step.obs["depth"], (t + 1) * STEP_NS))
            keypoints.append(step.info["ground_truth"]["keypoints"])
            success = bool(step.info["success"])
        return ReplayedEpisode(flows, keypoints, success)
    finally:
        env.close()
