"""Pyramidal LK with the forward-backward check, lifted with depth: accuracy and what it refuses."""

from __future__ import annotations

import cv2
import numpy as np

from flora.flow.camera import lift
from flora.flow.tracker import LKConfig, LKTracker, PointTracker, RgbdFrame
from tests.unit.flow.scene import HEIGHT, WIDTH, K, texture

BIG = texture((HEIGHT + 40, WIDTH + 40), seed=4, blur=1.5)


def _frame(du: float, dv: float, depth_value: float = 0.9, stamp: int = 0) -> RgbdFrame:
    """The texture shifted by (du, dv) pixels, on a flat surface at ``depth_value``."""
    m = np.array([[1.0, 0.0, du - 20.0], [0.0, 1.0, dv - 20.0]])
    rgb = cv2.warpAffine(BIG, m, (WIDTH, HEIGHT), flags=cv2.INTER_CUBIC)
    return RgbdFrame(rgb, np.full((HEIGHT, WIDTH), depth_value, np.float32), stamp)


def test_lk_is_a_point_tracker() -> None:
    assert isinstance(LKTracker(), PointTracker)


def test_tracks_a_moving_texture_to_a_fraction_of_a_pixel() -> None:
    rng = np.random.default_rng(0)
    uv0 = rng.uniform([40, 40], [WIDTH - 60, HEIGHT - 60], size=(50, 2))
    tracker = LKTracker()
    tracker.start(_frame(0, 0), uv0, K)
    velocity = np.array([1.7, -0.9])  # pixels per frame
    for t in range(1, 11):
        state = tracker.step(_frame(*(velocity * t), stamp=t))
    expected = uv0 + velocity * 10
    err = np.linalg.norm(state.uv - expected, axis=1)
    assert state.visible.mean() > 0.95
    assert np.median(err[state.visible]) < 0.15
    # Lifting is the pinhole model at the tracked pixel and the surface depth.
    assert np.allclose(state.xyz[state.visible], lift(state.uv[state.visible], np.full(state.visible.sum(), 0.9), K))


def test_forward_backward_check_drops_points_whose_surface_changed() -> None:
    uv0 = np.array([[60.0, 60.0], [130.0, 100.0]])
    tracker = LKTracker(LKConfig(fb_threshold=0.5))
    tracker.start(_frame(0, 0), uv0, K)
    nxt = _frame(1, 0, stamp=1)
    rgb = nxt.rgb.copy()
    rgb[40:80, 40:80] = texture((40, 40), seed=123)  # the first point's surroundings are replaced
    state = tracker.step(RgbdFrame(rgb, nxt.depth, 1))
    assert not state.visible[0] and state.visible[1]


def test_points_over_missing_depth_are_not_visible_and_not_made_up() -> None:
    uv0 = np.array([[60.0, 60.0], [130.0, 100.0]])
    tracker = LKTracker()
    tracker.start(_frame(0, 0), uv0, K)
    nxt = _frame(0.5, 0.5, stamp=1)
    depth = nxt.depth.copy()
    depth[50:75, 50:75] = np.nan
    state = tracker.step(RgbdFrame(nxt.rgb, depth, 1))
    assert not state.visible[0] and state.visible[1]
    assert np.isfinite(state.xyz[1]).all()


def test_replace_swaps_in_new_queries() -> None:
    uv0 = np.array([[60.0, 60.0], [130.0, 100.0]])
    tracker = LKTracker()
    frame = _frame(0, 0)
    tracker.start(frame, uv0, K)
    state = tracker.replace(np.array([0]), np.array([[90.0, 70.0]]), frame)
    assert np.allclose(state.uv[0], [90.0, 70.0]) and state.visible[0]
    assert np.allclose(state.xyz[0], lift(np.array([[90.0, 70.0]]), np.array([0.9]), K)[0])
