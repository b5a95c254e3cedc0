"""Demos (flows + success + oracle signals) cached as ``.npz``, so a benchmark rerun skips the Flow-Generator.

Shared by ``bench/reward_quality.py`` (the project's sim tasks) and :mod:`flora.eval.metaworld_bench`.
The file holds the flow of every frame, the per-frame success flags and stamps, the oracle stage
and progress when there are any, the relocation method used and the source bag's name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.learning.dataset import Demo

__all__ = ["load_demo_npz", "save_demo_npz"]


def save_demo_npz(demo: Demo, method: str, path: Path) -> None:
    """Write ``demo`` (and how its RoIs were relocated) to ``path``; atomically, so a killed run leaves no half file."""
    f0 = demo.flows[0]
    n = demo.length
    stages = demo.oracle_stages if demo.oracle_stages is not None else np.full(n, -1, dtype=np.int64)
    progress = demo.oracle_progress if demo.oracle_progress is not None else np.full(n, np.nan)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(
        tmp, names=np.array(f0.names), counts=f0.counts, frame=np.array(f0.canonical_frame_id),
        points=np.stack([f.points for f in demo.flows]), visible=np.stack([f.visible for f in demo.flows]),
        successes=demo.successes, stamps=demo.stamps_ns, stages=stages, progress=progress,
        method=np.array(method), bag=np.array(str(demo.bag)), source=np.array(demo.flow_source))
    tmp.replace(path)


def load_demo_npz(path: Path) -> tuple[Demo, str]:
    """The demo saved by :func:`save_demo_npz` and its relocation method."""
    z = np.load(path, allow_pickle=False)
    names = tuple(str(n) for n in z["names"])
    flows = tuple(MotionFlow(names, z["counts"], p, v, str(z["frame"])) for p, v in zip(z["points"], z["visible"],
                                                                                        strict=True))
    stages = z["stages"] if np.any(z["stages"] >= 0) else None
    progress = z["progress"] if np.all(np.isfinite(z["progress"])) else None
    source = str(z["source"]) if "source" in z.files else "generator"
    demo = Demo(bag=Path(str(z["bag"])), flows=flows, successes=z["successes"], stamps_ns=z["stamps"],
                oracle_stages=stages, oracle_progress=progress, flow_source=source)
    return demo, str(z["method"])
