"""Pinhole lifting exactly, depth lookup and the handling of missing depth."""

from __future__ import annotations

import numpy as np
import pytest

from flora.flow.camera import CameraIntrinsics, clean_depth, lift, project, sample_depth, support_foreground

K = CameraIntrinsics(fx=300.0, fy=310.0, cx=159.5, cy=119.5, width=320, height=240)


def test_lift_is_the_pinhole_model() -> None:
    uv = np.array([[159.5, 119.5], [0.0, 0.0], [319.0, 17.25]])
    z = np.array([1.0, 2.0, 0.5])
    xyz = lift(uv, z, K)
    expected = np.stack([(uv[:, 0] - K.cx) * z / K.fx, (uv[:, 1] - K.cy) * z / K.fy, z], axis=1)
    assert np.array_equal(xyz, expected)
    assert np.allclose(project(xyz, K), uv, atol=1e-12)
    assert np.isnan(lift(np.array([[10.0, 10.0]]), np.array([np.nan]), K)).all()


def test_intrinsics_from_what_the_sim_and_camera_info_give() -> None:
    assert (
        CameraIntrinsics.from_any({"fx": 300.0, "fy": 310.0, "cx": 159.5, "cy": 119.5, "width": 320, "height": 240})
        == K
    )
    assert CameraIntrinsics.from_any((300.0, 310.0, 159.5, 119.5, 320, 240)) == K
    with pytest.raises(ValueError):
        CameraIntrinsics.from_any({"fx": 1.0})
    with pytest.raises(ValueError, match="aligned"):
        K.check_image(np.zeros((10, 10)), "depth frame")


def test_missing_depth_becomes_nan() -> None:
    raw = np.array([[0.0, np.nan, np.inf, 1.5, 50.0]], dtype=np.float32)
    assert np.array_equal(np.isnan(clean_depth(raw, 0.1, 4.0)), [[True, True, True, False, True]])
    mm = np.array([[0, 1500]], dtype=np.uint16)  # RealSense 16UC1
    out = clean_depth(mm, 0.1, 4.0)
    assert np.isnan(out[0, 0]) and out[0, 1] == pytest.approx(1.5)


def test_sample_depth_never_mixes_surfaces() -> None:
    depth = np.full((5, 5), 1.0, np.float32)
    depth[:, 3:] = 0.8  # a step: foreground on the right
    depth[0, 0] = np.nan
    uv = np.array([[2.6, 2.0], [0.0, 0.0], [-3.0, 1.0]])
    z = sample_depth(depth, uv)
    assert z[0] == pytest.approx(0.8) and np.isnan(z[1]) and np.isnan(z[2])  # nearest pixel; hole; outside
    # With the point's previous depth, the neighbour on its own surface is read, not the other side.
    assert sample_depth(depth, uv[:1], reference_z=np.array([1.0]))[0] == pytest.approx(1.0)
    assert np.isnan(sample_depth(depth, np.array([[4.0, 2.0]]), reference_z=np.array([0.5]), max_jump=0.05)[0])


def test_support_foreground_needs_no_intrinsics() -> None:
    v, _ = np.mgrid[0:60, 0:80]
    depth = (1.0 / (0.8 + 0.002 * v)).astype(np.float32)  # an oblique plane: 1/z affine in (u, v)
    depth[20:30, 30:40] -= 0.05
    fg = support_foreground(depth)
    assert fg[20:30, 30:40].all() and fg.sum() == 100
