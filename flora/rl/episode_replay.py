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


def replay_episode(task: str, variant: str, seed: int, actions: Sequence[Sequence[float]], spec: RoiSpec,
                   config: FlowConfig | None = None, image_size: int = 224) -> ReplayedEpisode:
    """The flows and true keypoints of ``actions`` from the sim's ``seed``; stops early on success."""
    from flora.robot.safety import BridgeLimits, SafetyFilter
    from flora.robot.sim_driver import SimArmDriver
    from flora.sim import make_env

    env = make_env(task, variant, image_size=image_size)
    try:
        driver, bridge = SimArmDriver(env), SafetyFilter(BridgeLimits())
        rotation = bool(env.rotation)
        step = driver.reset(seed=seed)
        generator = FlowGenerator(spec, config or FlowConfig())
        flows = [generator.start(step.obs["rgb"], step.obs["depth"], env.camera_intrinsics(), STEP_NS)]
        keypoints = [step.info["ground_truth"]["keypoints"]]
        success = bool(step.info["success"])
        for t, action in enumerate(actions, start=1):
            if success:
                break
            delta, gripper = to_physical(np.asarray(action, float), TRANSLATION_SCALE, ROTATION_SCALE, rotation)
            command = bridge.act(delta, gripper, driver.measured(), now=t * STEP_NS / 1e9, rate_limited=False)
            driver.set_gripper(command.gripper)
            driver.set_target(command.target.position, command.target.quaternion)
            step = driver.step()
            flows.append(generator.step(step.obs["rgb"], step.obs["depth"], (t + 1) * STEP_NS))
            keypoints.append(step.info["ground_truth"]["keypoints"])
            success = bool(step.info["success"])
        return ReplayedEpisode(flows, keypoints, success)
    finally:
        env.close()
