"""Synthetic demonstrations for the reward-learning tests: flows, Demo objects and tiny MCAP bags.

A three-stage "reach, carry, done" task in the object frame: RoIs ``hand``, ``block``, ``bin``. The
hand moves from above onto the block (stage 0), then hand and block move together to the bin
(stage 1), and the last frame (success) is stage 2. Timing and positions vary with the seed, and
every point gets a little tracking noise, so programs fitted on some demos must generalise to others.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flora.bags import BagWriter
from flora.flow import MotionFlow
from flora.learning.dataset import Demo
from flora.learning.task_spec import TaskSpec
from flora_msgs_py import convert

STEP_NS = 100_000_000
ROIS = ("hand", "block", "bin")


def spec() -> TaskSpec:
    """A task spec no built-in code has seen."""
    return TaskSpec.from_dict({
        "task": "block_to_bin",
        "description": "Pick the block up with the hand and carry it into the bin.",
        "rois": list(ROIS),
        "subtasks": [
            {"name": "reach_block", "description": "move the hand onto the block"},
            {"name": "carry_block", "description": "carry the block with the hand to the bin"},
            {"name": "in_bin", "description": "the block is in the bin"},
        ],
    })


def _cloud(center: np.ndarray, rng: np.random.Generator, n: int = 10, radius: float = 0.01) -> np.ndarray:
    return center + radius * rng.standard_normal((n, 3))


def episode(seed: int, steps: int | None = None, noise: float = 0.002, hold: int = 0) -> tuple[
        list[MotionFlow], np.ndarray, np.ndarray, np.ndarray]:
    """(flows, successes, true stages, true progress) of one synthetic demonstration; ``hold``: frames
    it stays at rest in the last stage after its first success (as a lid left open does)."""
    rng = np.random.default_rng(seed)
    steps = steps or int(rng.integers(26, 34))
    reach_end = int(steps * rng.uniform(0.4, 0.55))
    block0 = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.02])
    hand0 = block0 + np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.25])
    bin_c = np.array([0.3 + rng.uniform(-0.03, 0.03), 0.1, 0.01])
    shapes = {r: _cloud(np.zeros(3), rng) for r in ROIS}
    flows, stages, progress = [], [], []
    for t in range(steps):
        if t <= reach_end:
            a = t / reach_end
            hand, block, stage = hand0 + a * (block0 + np.array([0.0, 0.0, 0.02]) - hand0), block0, 0
            prog = 0.5 * a
        else:
            a = (t - reach_end) / (steps - 1 - reach_end)
            block = block0 + a * (bin_c + np.array([0.0, 0.0, 0.03]) - block0)
            hand, stage = block + np.array([0.0, 0.0, 0.02]), 1
            prog = 0.5 + 0.5 * a
        if t == steps - 1:
            stage, prog = 2, 1.0
        groups = {"hand": hand + shapes["hand"], "block": block + shapes["block"], "bin": bin_c + shapes["bin"]}
        groups = {k: v + noise * rng.standard_normal(v.shape) for k, v in groups.items()}
        flows.append(MotionFlow.from_groups(groups))
        stages.append(stage)
        progress.append(prog)
    for _ in range(hold):
        groups = {"hand": hand + shapes["hand"], "block": block + shapes["block"], "bin": bin_c + shapes["bin"]}
        flows.append(MotionFlow.from_groups({k: v + noise * rng.standard_normal(v.shape) for k, v in groups.items()}))
        stages.append(2)
        progress.append(1.0)
    successes = np.zeros(len(flows), dtype=bool)
    successes[steps - 1:] = True
    return flows, successes, np.array(stages), np.array(progress)


def demo(seed: int, **kw) -> Demo:
    flows, successes, stages, progress = episode(seed, **kw)
    return Demo(bag=Path(f"synthetic_seed{seed}.mcap"), flows=tuple(flows), successes=successes,
                stamps_ns=np.arange(len(flows), dtype=np.int64) * STEP_NS, oracle_stages=stages,
                oracle_progress=progress)


def write_bag(path: Path, seed: int, *, with_flow: bool = True, with_success: bool = True,
              with_truth: bool = True, names: tuple[str, ...] | None = None, **kw) -> Path:
    """A bag as the recorder/tracker would write it: /flora/flow, /flora/success, sim ground truth."""
    flows, successes, stages, progress = episode(seed, **kw)
    with BagWriter(path, metadata={"flora.episode": {"task": "block_to_bin", "seed": str(seed)}}) as bag:
        for t, (flow, ok, st, pr) in enumerate(zip(flows, successes, stages, progress, strict=True)):
            stamp = (t + 1) * STEP_NS
            if names is not None:
                flow = MotionFlow(names, flow.counts, flow.points, flow.visible)
            if with_flow:
                bag.write("/flora/flow", "flora_msgs/msg/FlowState", convert.flow_state_fields(flow, stamp, 1, t),
                          stamp)
            if with_success:
                bag.write("/flora/success", "flora_msgs/msg/SuccessSignal",
                          convert.success_signal_fields(bool(ok), "sim", stamp, 1, t), stamp)
            if with_truth:
                bag.write("/sim/ground_truth/state", "flora_msgs/msg/SimGroundTruth", convert.sim_ground_truth_fields(
                    {"tip": [0.0, 0.0, 0.0]}, float(pr), int(st), spec().subtasks[int(st)].name, bool(ok), stamp, 1, t),
                    stamp)
    return path
