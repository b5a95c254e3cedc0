"""Camera geometry: intrinsics from the field of view, projection conventions, placement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flora.sim.camera import CameraSpec, Intrinsics, backproject, project


def test_intrinsics_follow_mujocos_vertical_field_of_view():
    k = Intrinsics.from_fovy(60.0, width=320, height=240)
    assert k.fy == pytest.approx(120.0 / math.tan(math.radians(30.0)))
    assert k.fx == k.fy  # square pixels
    assert (k.cx, k.cy) == (159.5, 119.5)  # pixel centres at integers
    np.testing.assert_allclose(k.matrix(), [[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]])


def test_project_and_backproject_are_inverses_in_opencv_axes():
    k = Intrinsics.from_fovy(45.0, 224, 224)
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.3]
    # A point straight ahead (camera +z) lands on the principal point.
    uv, z = project(pose[:3, 3] + [0.0, 0.0, 2.0], k, pose)
    np.testing.assert_allclose(uv[0], [k.cx, k.cy])
    assert z[0] == pytest.approx(2.0)
    # x right, y down.
    uv, _ = project(pose[:3, 3] + [0.1, 0.1, 1.0], k, pose)
    assert uv[0, 0] > k.cx and uv[0, 1] > k.cy
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.5, -0.5, 0.5], [0.5, 0.5, 3.0], size=(20, 3)) + pose[:3, 3]
    uv, z = project(points, k, pose)
    np.testing.assert_allclose(backproject(uv, z, k, pose), points, atol=1e-12)


def test_camera_spec_looks_at_its_target_with_the_image_up_toward_the_sky():
    spec = CameraSpec(lookat=(0.5, 0.0, 0.0), distance=1.0, azimuth_deg=-90.0, elevation_deg=30.0)
    pos = spec.position()
    np.testing.assert_allclose(pos, [0.5, -math.cos(math.radians(30)), 0.5], atol=1e-12)
    right, up = spec.xyaxes()[:3], spec.xyaxes()[3:]
    forward = np.cross(up, right)  # MuJoCo cameras look along -z = up x right
    np.testing.assert_allclose(forward, (np.array(spec.lookat) - pos) / 1.0, atol=1e-12)
    assert up[2] > 0 and abs(right[2]) < 1e-12
    assert spec.rotated(45.0).azimuth_deg == -45.0
