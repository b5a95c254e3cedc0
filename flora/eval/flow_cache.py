"""Demos (flows + success + oracle signals) cached as ``.npz``, so a benchmark rerun skips the Flow-Generator.

Shared by ``bench/reward_quality.py`` (the project's sim tasks) and :mod:`flora.eval.metaworld_bench`.
The file holds the flow of every frame, the per-frame success flags and stamps, the oracle stage
and progress when there are any, the relocation method used, the source bag's name and the
fingerprint of the generator that made the flow (:func:`flow_fingerprint`): a flow from another
generator version or configuration reads as missing, so a benchmark never scores stale flows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.learning.dataset import Demo

__all__ = ["flow_fingerprint", "load_demo_npz", "save_demo_npz"]


def flow_fingerprint(config=None) -> str:
    """Short digest of the Flow-Generator's version and configuration (default: ``FlowConfig()``)."""
    from flora.flow.generator import GENERATOR_VERSION, FlowConfig

    fields = dataclasses.asdict(config if config is not None else FlowConfig())
    text = json.dumps({"version": GENERATOR_VERSION, **fields}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_demo_npz(demo: Demo, method: str, path: Path, fingerprint: str | None = None) -> None:
    """Write ``demo`` (and how its RoIs were relocated) to ``path``; atomically, so a killed run leaves no half file.
    ``fingerprint``: of the generator that made the flow (default: today's, :func:`flow_fingerprint`)."""
    f0 = demo.flows[0]
    n = demo.length
    stages = demo.oracle_stages if demo.oracle_stages is not None else np.full(n, -1, dtype=np.int64)
    progress = demo.oracle_progress if demo.oracle_progress is not None else np.full(n, np.nan)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(
        tmp, names=np.array(f0.names), counts=f0.counts, frame=np.array(f0.canonical_frame_id),
        points=np.stack([f.points for f in demo.flows]), visible=np.stack([f.visible for f in demo.flows]),
        centres=np.stack([np.full((len(f.names), 3), np.nan) if f.centres is None else f.centres for f in demo.flows]),
        successes=demo.successes, stamps=demo.stamps_ns, stages=stages, progress=progress,
        method=np.array(method), bag=np.array(str(demo.bag)), source=np.array(demo.flow_source),
        fingerprint=np.array(fingerprint or flow_fingerprint()))
    tmp.replace(path)


def load_demo_npz(path: Path, fingerprint: str | None = None) -> tuple[Demo, str] | None:
    """The demo saved by :func:`save_demo_npz` and its relocation method; None when the file is
    missing or its flow was made by another generator than ``fingerprint`` (default: today's)."""
    if not Path(path).is_file():
        return None
    z = np.load(path, allow_pickle=False)
    made_by = str(z["fingerprint"]) if "fingerprint" in z.files else ""
    if made_by != (fingerprint or flow_fingerprint()):
        return None
    names = tuple(str(n) for n in z["names"])
    centres = z["centres"] if "centres" in z.files else [None] * len(z["points"])
    flows = tuple(MotionFlow(names, z["counts"], p, v, str(z["frame"]), None if c is None or np.isnan(c).all() else c)
                  for p, v, c in zip(z["points"], z["visible"], centres, strict=True))
    stages = z["stages"] if np.any(z["stages"] >= 0) else None
    progress = z["progress"] if np.all(np.isfinite(z["progress"])) else None
    source = str(z["source"]) if "source" in z.files else "generator"
    demo = Demo(bag=Path(str(z["bag"])), flows=flows, successes=z["successes"], stamps_ns=z["stamps"],
                oracle_stages=stages, oracle_progress=progress, flow_source=source)
    return demo, str(z["method"])
