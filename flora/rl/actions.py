"""The policy's action in [-1, 1] ⇄ the physical command the bridge receives (metres, radians, gripper).

The learner publishes ``Action`` in physical units (what a real arm's bridge clips and executes);
demonstration bags store the same physical actions, and the demo buffer needs them back in the
policy's normalised range. Both directions live here so the scales can never disagree. Layout:
``[dx, dy, dz, (drx, dry, drz,) gripper]``; the gripper is -1 open … +1 closed for the policy and
0 open … 1 closed for the bridge.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["ROTATION_SCALE", "TRANSLATION_SCALE", "to_normalised", "to_physical"]

TRANSLATION_SCALE = 0.04
"""Default metres per unit of action: the bridge's default step limit (``BridgeLimits.max_step_translation``).
Scripted demos lead the measured pose by up to 3.6 cm (:func:`flora.sim.record.executed_action`); with a
smaller scale their fastest actions would clip and the policy could not move as they did."""
ROTATION_SCALE = 0.3
"""Default radians per unit of action (the bridge's ``max_step_rotation``; demos turn up to 0.26 rad a step)."""


def to_physical(
    action: np.ndarray, translation_scale: float, rotation_scale: float, rotation: bool
) -> tuple[np.ndarray, float]:
    """Policy action (clipped to [-1, 1]) → (end-effector delta in metres / radians, gripper in [0, 1])."""
    a = np.clip(np.asarray(action, np.float64).reshape(-1), -1.0, 1.0)
    expected = 7 if rotation else 4
    if a.size != expected:
        raise ValueError(f"to_physical: action must have {expected} values (rotation={rotation}), got {a.size}")
    delta = a[:3] * translation_scale
    if rotation:
        delta = np.concatenate([delta, a[3:6] * rotation_scale])
    return delta, float((a[-1] + 1.0) / 2.0)


def to_normalised(
    delta: Sequence[float] | np.ndarray, gripper: float, translation_scale: float, rotation_scale: float,
    rotation: bool,
) -> np.ndarray:
    """Inverse of :func:`to_physical` (clipped to [-1, 1]): what the policy would have output."""
    d = np.asarray(delta, np.float64).reshape(-1)
    parts = [d[:3] / translation_scale]
    if rotation:
        if d.size < 6:
            raise ValueError(f"to_normalised: rotation needs a 6-value delta, got {d.size}")
        parts.append(d[3:6] / rotation_scale)
    parts.append([2.0 * float(gripper) - 1.0])
    return np.clip(np.concatenate(parts), -1.0, 1.0)
