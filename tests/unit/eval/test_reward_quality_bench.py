"""bench/reward_quality.py's horizon score: an ended episode is held in its final state, scored as the node
reports that state held on — a stage entered on the success frame counts, though the causal median hid it
in the value reported on that frame."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from flora.artifact import RewardArtifact
from flora.flow import MotionFlow
from flora.potential import ParameterSpec, PotentialProgram
from flora.reward import score_episode

ROOT = Path(__file__).resolve().parents[3]
# Stage 1 once the block is within 5 cm of the bin (the success frame here), else the way there.
PROGRAM = """
def potential(o_t, o_0, theta):
    d = distance(o_t, "block", "bin")
    if d < theta["near"]:
        return stage_progress(1, 2, 1.0), 1
    return stage_progress(0, 2, progress(d, distance(o_0, "block", "bin"), theta["near"])), 0
"""


def load_bench():
    spec = importlib.util.spec_from_file_location("reward_quality_bench", ROOT / "bench" / "reward_quality.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _flows(xs: list[float]) -> list[MotionFlow]:
    cloud = 0.005 * np.random.default_rng(0).standard_normal((8, 3))
    bin_at = cloud + np.array([0.3, 0.0, 0.0])
    return [MotionFlow.from_groups({"block": cloud + np.array([x, 0.0, 0.02]), "bin": bin_at}) for x in xs]


@pytest.fixture(scope="module")
def artifact() -> RewardArtifact:
    program = PotentialProgram("to_bin", PROGRAM, (ParameterSpec("near", 0.01, 0.1, 0.05),))
    return RewardArtifact(program=program, theta={"near": 0.05}, gamma=0.99, num_milestones=2, phi_max=1.0,
                          bonuses=0.1, roi_spec={"names": ["block", "bin"]})


def test_a_stage_entered_on_the_success_frame_counts_in_the_held_state(artifact: RewardArtifact) -> None:
    bench = load_bench()
    flows = _flows([0.0, 0.05, 0.10, 0.15, 0.20, 0.28])  # the last frame is within 5 cm: stage 1, φ = 1
    rows = score_episode(artifact, flows, [False] * 5 + [True])
    assert rows[-1].stage == 1 and rows[-1].potential < 1.0  # the median of (φ_{T-2}, φ_{T-1}, 1) lags
    assert bench._held_potential(artifact, flows) == pytest.approx(1.0)
    # A state held on short of the bin keeps what the node reports there.
    short = _flows([0.0, 0.05, 0.10, 0.15, 0.20, 0.20])
    assert bench._held_potential(artifact, short) == pytest.approx(
        score_episode(artifact, short, [False] * 6)[-1].potential)


def test_the_horizon_sum_holds_an_ended_episode_in_its_final_state() -> None:
    bench = load_bench()
    ended = {"steps": 3, "potentials": [0.0, 0.2, 0.4], "held_potential": 1.0, "progress": [0.0, 0.5, 1.0]}
    ran_on = {"steps": 5, "potentials": [0.0, 0.1, 0.2, 0.3, 0.3], "held_potential": 0.3,
              "progress": [0.0, 0.1, 0.2, 0.3, 0.3]}
    bench._horizon_sums([ended, ran_on])
    assert ended["horizon_potential"] == pytest.approx(0.6 + 2 * 1.0)
    assert ended["horizon_progress"] == pytest.approx(1.5 + 2 * 1.0)
    assert ran_on["horizon_potential"] == pytest.approx(0.9)
