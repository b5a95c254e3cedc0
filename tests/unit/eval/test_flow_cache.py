"""The benchmarks' flow cache: a flow made by another generator version or configuration reads as
missing, so a rerun after a Flow-Generator change recomputes it instead of scoring a stale one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flora.eval.flow_cache import flow_fingerprint, load_demo_npz, save_demo_npz
from flora.flow import FlowConfig
from flora.flow.motion_flow import MotionFlow
from flora.learning.dataset import Demo


def _demo() -> Demo:
    rng = np.random.default_rng(0)
    flows = tuple(MotionFlow(("gripper", "object"), np.array([3, 2]), rng.normal(size=(5, 3)), np.ones(5, bool),
                             centres=rng.normal(size=(2, 3))) for _ in range(4))
    return Demo(bag=Path("ep.mcap"), flows=flows, successes=np.array([0, 0, 1, 1], bool),
                stamps_ns=np.arange(4, dtype=np.int64) * 100, oracle_progress=np.linspace(0, 1, 4))


def test_a_flow_from_this_generator_loads_back_exactly(tmp_path: Path) -> None:
    demo = _demo()
    save_demo_npz(demo, "default spec", tmp_path / "ep.flow.npz")
    loaded, method = load_demo_npz(tmp_path / "ep.flow.npz")
    assert method == "default spec" and loaded.length == demo.length
    np.testing.assert_array_equal(loaded.flows[2].points, demo.flows[2].points)
    np.testing.assert_array_equal(loaded.flows[2].centres, demo.flows[2].centres)
    np.testing.assert_array_equal(loaded.oracle_progress, demo.oracle_progress)


def test_a_flow_from_another_generator_or_config_reads_as_missing(tmp_path: Path) -> None:
    path = tmp_path / "ep.flow.npz"
    assert load_demo_npz(path) is None  # no file
    save_demo_npz(_demo(), "default spec", path, fingerprint=flow_fingerprint(FlowConfig(points_per_roi=8)))
    assert load_demo_npz(path) is None  # made with other settings than today's defaults
    assert load_demo_npz(path, flow_fingerprint(FlowConfig(points_per_roi=8))) is not None
    assert flow_fingerprint() != flow_fingerprint(FlowConfig(tool_roi=""))


def test_a_flow_cached_before_fingerprints_reads_as_missing(tmp_path: Path) -> None:
    path = tmp_path / "old.flow.npz"
    save_demo_npz(_demo(), "default spec", path)
    with np.load(path) as z:
        fields = {k: z[k] for k in z.files if k != "fingerprint"}
    np.savez_compressed(path, **fields)
    assert load_demo_npz(path) is None
