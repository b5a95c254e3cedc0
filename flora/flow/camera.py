"""Pinhole geometry of the aligned RGB-D camera: intrinsics, lifting pixels to 3D, depth sampling.

Conventions (the same as :mod:`flora.sim.camera` and the RealSense driver's optical frame): pixel
``(u, v)`` is column ``u``, row ``v``, pixel centres at integer coordinates; camera axes x right,
y down, z forward; depth is the z-distance in metres, aligned to the colour image, with NaN (or 0,
or a non-finite value) where there is no reading.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels of the colour image (the aligned depth shares them)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0 and np.isfinite([self.fx, self.fy, self.cx, self.cy]).all()):
            raise ValueError(f"intrinsics need finite fx, fy > 0; got {self}")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"intrinsics need a positive image size; got {self.width}x{self.height}")

    @classmethod
    def from_any(cls, value: Any) -> CameraIntrinsics:
        """From this class, anything with ``fx fy cx cy width height`` attributes (the sim's
        ``Intrinsics``), a mapping with those keys (``intrinsics_from_camera_info``), or a tuple
        ``(fx, fy, cx, cy, width, height)``."""
        if isinstance(value, cls):
            return value
        keys = ("fx", "fy", "cx", "cy", "width", "height")
        if isinstance(value, Mapping):
            missing = [k for k in keys if k not in value]
            if missing:
                raise ValueError(f"intrinsics mapping lacks {missing}")
            fields = [value[k] for k in keys]
        elif all(hasattr(value, k) for k in keys):
            fields = [getattr(value, k) for k in keys]
        else:
            try:
                fields = list(value)
            except TypeError:
                raise ValueError(f"cannot read intrinsics from {value!r}") from None
            if len(fields) != 6:
                raise ValueError(f"intrinsics tuple must be (fx, fy, cx, cy, width, height); got {value!r}")
        fx, fy, cx, cy, w, h = fields
        return cls(float(fx), float(fy), float(cx), float(cy), int(w), int(h))

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def check_image(self, image: np.ndarray, what: str) -> None:
        """Raise when ``image`` is not ``height x width`` (depth must be aligned to colour)."""
        if image.shape[0] != self.height or image.shape[1] != self.width:
            raise ValueError(
                f"{what} is {image.shape[1]}x{image.shape[0]} but the intrinsics are for "
                f"{self.width}x{self.height} (depth must be aligned to the colour image)"
            )


def lift(uv: np.ndarray, z: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` of pixels ``(N, 2)`` at depths ``(N,)``: the pinhole inverse
    ``X = (u - cx) z / fx, Y = (v - cy) z / fy, Z = z``. NaN depth gives NaN points."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    return np.stack([(uv[:, 0] - k.cx) * z / k.fx, (uv[:, 1] - k.cy) * z / k.fy, z], axis=1)


def project(xyz: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` (points behind the camera give NaN)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    z = np.where(xyz[:, 2] > 0, xyz[:, 2], np.nan)
    return np.stack([k.fx * xyz[:, 0] / z + k.cx, k.fy * xyz[:, 1] / z + k.cy], axis=1)


def clean_depth(depth: np.ndarray, min_depth: float, max_depth: float) -> np.ndarray:
    """Depth as float32 metres with NaN wherever there is no usable reading.

    ``uint16`` input is read as millimetres (RealSense ``16UC1``). Zeros, non-finite values and
    readings outside ``[min_depth, max_depth]`` (the sim's far plane, sky, sensor saturation) all
    become NaN, so a point over them is never lifted to a made-up position.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W); got shape {depth.shape}")
    # uint16 is RealSense's 16UC1 in millimetres; anything else is metres already.
    out = depth.astype(np.float32) / 1000.0 if depth.dtype == np.uint16 else depth.astype(np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(out) | (out < min_depth) | (out > max_depth)
    out[bad] = np.nan
    return out


_NEIGHBOURS = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, -1), (-1, 1), (1, 1)])


def sample_depth(
    depth: np.ndarray, uv: np.ndarray, reference_z: np.ndarray | None = None, max_jump: float = np.inf
) -> np.ndarray:
    """Depth ``(N,)`` under sub-pixel positions ``(N, 2)``; NaN outside the image or without a reading.

    Depth is not interpolated: across an object's silhouette a bilinear mix of foreground and
    background is a point in mid-air. Without ``reference_z`` the nearest pixel is read. With it
    (e.g. each point's depth in the previous frame), the 3x3 neighbourhood value closest to the
    reference is taken — a point on a silhouette stays on its own surface — and a value further
    than ``max_jump`` from the reference counts as no reading.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = depth.shape
    n = len(uv)
    out = np.full(n, np.nan, dtype=np.float64)
    finite = np.isfinite(uv).all(axis=1)
    iu = np.full(n, -1, dtype=np.int64)
    iv = np.full(n, -1, dtype=np.int64)
    iu[finite] = np.rint(uv[finite, 0]).astype(np.int64)
    iv[finite] = np.rint(uv[finite, 1]).astype(np.int64)
    inside = finite & (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    if reference_z is None:
        out[inside] = depth[iv[inside], iu[inside]]
        return out
    ref = np.asarray(reference_z, dtype=np.float64).reshape(-1)
    cu = np.clip(iu[:, None] + _NEIGHBOURS[None, :, 0], 0, w - 1)
    cv = np.clip(iv[:, None] + _NEIGHBOURS[None, :, 1], 0, h - 1)
    cand = depth[cv, cu].astype(np.float64)  # (N, 9)
    with_ref = np.isfinite(ref)
    # Points without a reference depth (just seeded on a hole) fall back to the nearest pixel.
    out[inside & ~with_ref] = cand[inside & ~with_ref, 0]
    sel = inside & with_ref
    if np.any(sel):
        diff = np.abs(cand[sel] - ref[sel, None])
        diff[~np.isfinite(diff)] = np.inf
        best = np.argmin(diff, axis=1)
        value = cand[sel][np.arange(len(best)), best]
        value[diff[np.arange(len(best)), best] > max_jump] = np.nan
        out[sel] = value
    return out


def lift_image(
    depth: np.ndarray, k: CameraIntrinsics, mask: np.ndarray | None = None, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of every pixel with a reading (under ``mask``, on a ``stride`` grid):
    ``(points (M, 3), pixels (M, 2))``."""
    h, w = depth.shape
    vs, us = np.mgrid[0:h:stride, 0:w:stride]
    z = depth[vs, us]
    keep = np.isfinite(z)
    if mask is not None:
        keep &= mask[vs, us]
    uv = np.stack([us[keep], vs[keep]], axis=1).astype(np.float64)
    return lift(uv, z[keep], k), uv


def support_foreground(
    depth: np.ndarray,
    min_height: float = 0.005,
    inlier_band: float = 0.01,
    iterations: int = 200,
    stride: int = 4,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """(H, W) bool: pixels closer to the camera than the dominant plane by more than ``min_height``.

    Needs no intrinsics: for a pinhole camera the inverse depth of a plane is affine in the pixel
    coordinates, ``1/z = a u + b v + c``, so RANSAC fits that on the depth image directly. Used
    where only an image and its depth are known (a spec's reference frame). The margin is along
    the ray, a little more than the height above the plane for an oblique camera.
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    vs, us = np.mgrid[0:h:stride, 0:w:stride]
    z = depth[vs, us]
    ok = np.isfinite(z) & (z > 0)
    u, v, inv = us[ok].astype(np.float64), vs[ok].astype(np.float64), 1.0 / z[ok]
    if len(inv) < 3:
        return np.zeros((h, w), dtype=bool)
    rng = rng or np.random.default_rng(0)
    design = np.stack([u, v, np.ones_like(u)], axis=1)
    best, best_count = None, -1
    for _ in range(iterations):
        idx = rng.choice(len(inv), size=3, replace=False)
        try:
            coef = np.linalg.solve(design[idx], inv[idx])
        except np.linalg.LinAlgError:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            count = int(np.sum(np.abs(1.0 / (design @ coef) - z[ok]) < inlier_band))
        if count > best_count:
            best, best_count = coef, count
    if best is None:
        return np.zeros((h, w), dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        inliers = np.abs(1.0 / (design @ best) - z[ok]) < inlier_band
    best, *_ = np.linalg.lstsq(design[inliers], inv[inliers], rcond=None)
    full_v, full_u = np.mgrid[0:h, 0:w]
    with np.errstate(divide="ignore", invalid="ignore"):
        plane_z = 1.0 / (best[0] * full_u + best[1] * full_v + best[2])
        return np.isfinite(depth) & (depth > 0) & (depth < plane_z - min_height)
