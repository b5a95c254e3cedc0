"""The canonical frame: the table plane from depth, anchors that do not care how densely a face is
sampled, and invariance — the same scene seen from any camera gives the same canonical points."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flora.flow.canonical import CanonicalFrame, CanonicalFrameError, anchor_point, build_frame, fit_plane
from flora.flow.roi import Anchor, FrameSpec


def _box_points(
    centre: tuple[float, float], size: tuple[float, float], height: float, yaw: float, step: float = 0.005
) -> np.ndarray:
    """World points of a box's top face and its four sides (what a camera could see of it)."""
    hx, hy = size[0] / 2, size[1] / 2
    xs, ys = np.arange(-hx, hx + 1e-9, step), np.arange(-hy, hy + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    top = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, height)], axis=1)
    zs = np.arange(0.01, height, step)
    sides = []
    for sx in (-hx, hx):
        gy2, gz = np.meshgrid(ys, zs)
        sides.append(np.stack([np.full(gy2.size, sx), gy2.ravel(), gz.ravel()], axis=1))
    for sy in (-hy, hy):
        gx2, gz = np.meshgrid(xs, zs)
        sides.append(np.stack([gx2.ravel(), np.full(gx2.size, sy), gz.ravel()], axis=1))
    pts = np.vstack([top, *sides])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return pts @ rot.T + [centre[0], centre[1], 0.0]


def _scene() -> dict[str, np.ndarray]:
    gx, gy = np.meshgrid(np.linspace(-0.4, 0.4, 60), np.linspace(-0.4, 0.4, 60))
    table = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    return {
        "table": table,
        "base": _box_points((0.05, -0.02), (0.16, 0.12), 0.09, 0.3),
        "peg": _box_points((-0.15, 0.12), (0.03, 0.03), 0.10, 0.0),
    }


def _camera_pose(azimuth: float, elevation: float, distance: float) -> np.ndarray:
    """World pose of a camera looking at the scene centre (OpenCV axes: z forward, y down)."""
    eye = distance * np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], axis=1)
    pose[:3, 3] = eye
    return pose


def _in_camera(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return (points - pose[:3, 3]) @ pose[:3, :3]


SPEC = FrameSpec(Anchor("base", "top"), Anchor("peg", "top"))


def _frame_from(pose: np.ndarray, scene: dict[str, np.ndarray]) -> CanonicalFrame:
    cam = {k: _in_camera(v, pose) for k, v in scene.items()}
    plane = fit_plane(np.vstack(list(cam.values())), threshold=0.004)
    return build_frame(SPEC, plane, {"base": cam["base"], "peg": cam["peg"]}, band=0.006)


@settings(max_examples=25, deadline=None)
@given(
    azimuth=st.floats(-np.pi, np.pi),
    elevation=st.floats(0.5, 1.3),
    distance=st.floats(0.6, 1.5),
    azimuth2=st.floats(-np.pi, np.pi),
    elevation2=st.floats(0.5, 1.3),
)
def test_same_scene_from_two_cameras_gives_the_same_canonical_points(
    azimuth: float, elevation: float, distance: float, azimuth2: float, elevation2: float
) -> None:
    scene = _scene()
    probe = np.array([[0.1, 0.2, 0.05], [-0.2, 0.0, 0.3], [0.0, -0.1, 0.0]])  # any world points
    results = []
    for pose in (_camera_pose(azimuth, elevation, distance), _camera_pose(azimuth2, elevation2, 1.0)):
        frame = _frame_from(pose, scene)
        results.append(frame.to_canonical(_in_camera(probe, pose)))
    assert np.abs(results[0] - results[1]).max() < 2e-3


def test_frame_axes_are_up_and_toward_the_x_anchor() -> None:
    scene = _scene()
    pose = _camera_pose(0.7, 0.8, 1.0)
    frame = _frame_from(pose, scene)
    world_rot = pose[:3, :3] @ frame.rotation
    assert np.allclose(world_rot[:, 2], [0, 0, 1], atol=1e-6)  # z: the table normal, up
    assert np.linalg.det(frame.rotation) == pytest.approx(1.0)
    origin_world = pose[:3, :3] @ frame.origin + pose[:3, 3]
    assert np.allclose(origin_world, [0.05, -0.02, 0.0], atol=2e-3)  # the base's top centre, on the table
    d = np.array([-0.15 - 0.05, 0.12 + 0.02])
    assert np.allclose(world_rot[:2, 0], d / np.linalg.norm(d), atol=2e-2)
    # Heights are heights above the table.
    assert frame.to_canonical(_in_camera(np.array([[0.3, 0.3, 0.07]]), pose))[0, 2] == pytest.approx(0.07, abs=1e-6)


def test_anchor_does_not_depend_on_sampling_density() -> None:
    pose = _camera_pose(0.3, 0.9, 1.0)
    top = _box_points((0.0, 0.0), (0.2, 0.1), 0.05, 0.4, step=0.002)
    top = top[top[:, 2] > 0.049]
    plane = fit_plane(_in_camera(np.vstack([_scene()["table"], top]), pose), threshold=0.004)
    # Sample the near half ten times more densely than the far half, as a perspective camera would.
    rng = np.random.default_rng(0)
    keep = (top[:, 0] < 0) | (rng.random(len(top)) < 0.1)
    dense = anchor_point(_in_camera(top, pose), plane)
    skewed = anchor_point(_in_camera(top[keep], pose), plane)
    assert np.linalg.norm(dense - skewed) < 3e-3
    assert np.linalg.norm(skewed - np.median(_in_camera(top[keep], pose), axis=0)) > 0.01  # a median would move


def test_no_table_or_coincident_anchors_is_an_error() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(CanonicalFrameError, match="support plane"):
        fit_plane(rng.normal(size=(500, 3)), threshold=0.004)
    plane = fit_plane(_in_camera(_scene()["table"], _camera_pose(0.0, 1.0, 1.0)), threshold=0.004)
    p = -plane.offset * plane.normal
    with pytest.raises(CanonicalFrameError, match="apart"):
        CanonicalFrame.from_anchors(plane, p, p + 0.001 * plane.normal)
