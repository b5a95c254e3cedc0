"""The policy's observation: proprioception + fixed-size features of the motion flow o_t.

Never simulator state: the policy sees what the robot reports about itself and what the tracker
reports about the RoIs, exactly like the reward program. The online learner and the demo relabelling
both call :func:`build_observation`, so the two can never drift apart.

Per RoI (in the order of ``roi_names``), :func:`flow_features` gives 7 numbers:

- its position (3, metres, canonical frame): the ``centroid`` primitive's, so the same position
  the reward program reads (the flow's carried centre, which does not move when the camera comes
  to see other faces of an object; the median of the visible points for a flow without one),
- that position minus the RoI's position in the episode's first frame o_0 (3): the motion so far,
- the fraction of its points that are visible (1).

TRAP: an RoI with no visible point has no centroid. Its 6 position numbers are then 0 and its
visible fraction 0 — a value the network can tell apart — rather than NaN (which would poison the
whole update) or a stale position (which would hide the occlusion).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.potential.primitives import centroid

__all__ = ["FEATURES_PER_ROI", "build_observation", "flow_features"]

FEATURES_PER_ROI = 7
"""Numbers per RoI in :func:`flow_features`: centroid (3), motion since o_0 (3), visible fraction (1)."""


def _centroid(flow: MotionFlow, name: str) -> tuple[np.ndarray | None, float]:
    visible = flow.roi_visible(name)
    if visible.size == 0 or not visible.any():
        return None, 0.0
    return centroid(flow, name), float(visible.mean())


def flow_features(flow: MotionFlow, roi_names: Sequence[str], first: MotionFlow | None = None) -> np.ndarray:
    """``len(roi_names) × 7`` float32 features of ``flow`` (``first`` is o_0; the flow itself when None)."""
    first = flow if first is None else first
    out = np.zeros((len(roi_names), FEATURES_PER_ROI), np.float32)
    for i, name in enumerate(roi_names):
        if not flow.has([name]):
            raise ValueError(f"flow_features: the flow has no RoI {name!r} (it has {list(flow.names)})")
        centroid, fraction = _centroid(flow, name)
        if centroid is None:
            continue
        start, _ = _centroid(first, name) if first.has([name]) else (None, 0.0)
        out[i, :3] = centroid
        out[i, 3:6] = 0.0 if start is None else centroid - start
        out[i, 6] = fraction
    return out.reshape(-1)


def build_observation(
    proprio: np.ndarray, flow: MotionFlow, roi_names: Sequence[str], first: MotionFlow | None = None
) -> np.ndarray:
    """``concat(proprio, flow_features(flow, roi_names, first))`` as a finite float32 vector."""
    proprio = np.asarray(proprio, np.float32).reshape(-1)
    obs = np.concatenate([proprio, flow_features(flow, roi_names, first)])
    if not np.all(np.isfinite(obs)):
        raise ValueError("build_observation: proprioception or flow is not finite")
    return obs
