"""Least-squares rigid motions between corresponding 3D point sets (Kabsch), batched.

Shared by the generator's rigidity gate (:func:`flora.flow.generator.rigid_inliers`, many 3-point
hypotheses at once) and the carried centre's motion fit (:mod:`flora.flow.carried_centre`, one set).
"""

from __future__ import annotations

import numpy as np

__all__ = ["kabsch"]


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (H, 3, 3) and translations (H, 3) with ``b ≈ R a + t``, least squares, for batches
    ``a``, ``b`` of (H, M, 3) corresponding points; a reflection is never returned."""
    ca, cb = a.mean(axis=1, keepdims=True), b.mean(axis=1, keepdims=True)
    h = np.einsum("hmi,hmj->hij", a - ca, b - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("hij,hjk->hik", vt.transpose(0, 2, 1), u.transpose(0, 2, 1))))
    fix = np.ones((len(a), 3))
    fix[:, 2] = d
    rot = np.einsum("hji,hj,hkj->hik", vt, fix, u)
    return rot, cb[:, 0] - np.einsum("hij,hj->hi", rot, ca[:, 0])
