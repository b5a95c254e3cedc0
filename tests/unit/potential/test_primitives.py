"""Flow primitives (flora.potential.primitives): values by hand, occlusion fallbacks, finiteness, registry."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from flora.potential import primitives as P
from flora.potential.primitives import PRIMITIVES, describe_primitives
from tests.builders import cluster, make_flow, moved, occluded, rotated, with_points

REQUIRED = (
    "centroid", "distance", "displacement", "displacement_norm", "height", "height_change", "axis_offset",
    "horizontal_distance", "rotation_angle", "rotation_about_axis", "spread", "visible_fraction", "clip",
    "sigmoid", "tolerance", "progress", "smooth_min", "smooth_max", "stage_progress",
)  # fmt: skip


@pytest.fixture
def scene():
    """Gripper 30 cm above an object at the origin, target 10 cm along +x."""
    return make_flow({"gripper": (0.0, 0.0, 0.3), "object": (0.0, 0.0, 0.0), "target": (0.1, 0.0, 0.0)})


# ---------------------------------------------------------------------------------------------------
# positions and occlusion


def test_centroid_is_the_per_axis_median_of_visible_points() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [3.0, 6.0, 9.0]])
    flow = make_flow({"a": pts})
    np.testing.assert_allclose(P.centroid(flow, "a"), np.median(pts, axis=0))
    odd = make_flow({"a": pts[:3]})
    np.testing.assert_allclose(P.centroid(odd, "a"), [1.0, 2.0, 3.0])


def test_centroid_ignores_a_mistracked_outlier() -> None:
    pts = cluster((0.0, 0.0, 0.0), n=9, radius=0.001)
    pts[0] = (5.0, 5.0, 5.0)
    assert np.linalg.norm(P.centroid(make_flow({"a": pts}), "a")) < 0.005


def test_occluded_points_do_not_count_while_any_point_is_visible() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [9.0, 9.0, 9.0]])
    flow = make_flow({"a": pts}, visible={"a": [True, True, False]})
    np.testing.assert_allclose(P.centroid(flow, "a"), [0.0, 0.0, 0.0])


def test_fully_occluded_roi_falls_back_to_last_estimates(scene) -> None:
    hidden = occluded(scene, "object")
    assert P.visible_fraction(hidden, "object") == 0.0
    np.testing.assert_allclose(P.centroid(hidden, "object"), P.centroid(scene, "object"))
    assert P.distance(hidden, "gripper", "object") == pytest.approx(P.distance(scene, "gripper", "object"))


def test_non_finite_points_are_ignored_and_all_non_finite_is_an_error() -> None:
    pts = np.array([[1.0, 1.0, 1.0], [np.nan, 0.0, 0.0], [1.0, 1.0, 1.0]])
    np.testing.assert_allclose(P.centroid(make_flow({"a": pts}), "a"), [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        P.centroid(make_flow({"a": np.full((2, 3), np.inf)}), "a")


def test_empty_and_unknown_rois_are_errors(scene) -> None:
    empty = make_flow({"a": np.zeros((0, 3)), "b": (0.0, 0.0, 0.0)})
    with pytest.raises(ValueError, match="no keypoints"):
        P.centroid(empty, "a")
    assert P.visible_fraction(empty, "a") == 0.0
    with pytest.raises(KeyError, match="handle"):
        P.centroid(scene, "handle")
    with pytest.raises(TypeError, match="MotionFlow"):
        P.centroid("not a flow", "a")


def test_roi_points_is_a_copy(scene) -> None:
    pts = P.roi_points(scene, "object")
    pts[:] = 100.0
    assert np.all(scene.roi_points("object") < 1.0)


def test_distances_offsets_and_heights(scene) -> None:
    g, o, t = (P.centroid(scene, n) for n in ("gripper", "object", "target"))
    assert P.distance(scene, "gripper", "object") == pytest.approx(np.linalg.norm(g - o))
    assert P.horizontal_distance(scene, "target", "object") == pytest.approx(np.linalg.norm((t - o)[:2]))
    assert P.horizontal_distance(scene, "gripper", "object") < 0.02  # directly above
    assert P.axis_offset(scene, "gripper", "object", "z") == pytest.approx(g[2] - o[2])
    assert P.axis_offset(scene, "gripper", "object", "z") > 0.25  # above ⇒ positive
    assert P.axis_offset(scene, "object", "gripper", 2) == pytest.approx(-(g[2] - o[2]))
    assert P.axis_offset(scene, "target", "object", "x") == pytest.approx(t[0] - o[0])
    assert P.height(scene, "gripper") == pytest.approx(g[2])
    with pytest.raises(ValueError, match="axis"):
        P.axis_offset(scene, "gripper", "object", "w")


def test_min_distance_matches_brute_force_also_across_blocks() -> None:
    a, b = cluster((0.0, 0.0, 0.0), n=300, radius=0.05, seed=4), cluster((0.2, 0.0, 0.0), n=400, radius=0.05, seed=5)
    flow = make_flow({"a": a, "b": b})
    brute = np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1))
    assert P.min_distance(flow, "a", "b") == pytest.approx(brute)
    assert P.min_distance(flow, "a", "b") <= P.distance(flow, "a", "b")


def test_displacements_since_the_first_frame(scene) -> None:
    later = moved(scene, "object", (0.03, -0.04, 0.12))
    np.testing.assert_allclose(P.displacement(later, scene, "object"), [0.03, -0.04, 0.12], atol=1e-12)
    assert P.displacement_norm(later, scene, "object") == pytest.approx(math.sqrt(0.03**2 + 0.04**2 + 0.12**2))
    assert P.height_change(later, scene, "object") == pytest.approx(0.12)
    assert P.displacement_norm(scene, scene, "gripper") == 0.0


# ---------------------------------------------------------------------------------------------------
# rotation


@pytest.mark.parametrize("axis", ["x", "y", "z", (1.0, 2.0, -0.5)])
@pytest.mark.parametrize("angle", [0.0, 0.3, -1.2, 2.9])
def test_rotation_angle_recovers_a_rigid_rotation(scene, axis, angle) -> None:
    later = moved(rotated(scene, "object", angle, axis), "object", (0.05, 0.1, -0.02))
    assert P.rotation_angle(later, scene, "object") == pytest.approx(abs(angle), abs=1e-9)


@pytest.mark.parametrize("angle", [0.4, -0.4, 1.5, -2.5])
def test_rotation_about_axis_is_signed_by_the_right_hand_rule(scene, angle) -> None:
    later = rotated(scene, "object", angle, "z")
    assert P.rotation_about_axis(later, scene, "object", "z") == pytest.approx(angle, abs=1e-9)
    assert P.rotation_about_axis(later, scene, "object", "x") == pytest.approx(0.0, abs=1e-9)


def test_rotation_about_axis_ignores_perpendicular_swing(scene) -> None:
    twist_then_swing = rotated(rotated(scene, "object", 0.5, "z"), "object", 0.3, "x")
    assert abs(P.rotation_about_axis(twist_then_swing, scene, "object", "z")) == pytest.approx(0.5, abs=0.05)


def test_rotation_uses_points_visible_in_both_frames(scene) -> None:
    later = rotated(scene, "object", 0.6, "y")
    # Corrupt two points and hide them: the remaining six still determine the rotation exactly.
    pts = later.roi_points("object").copy()
    pts[:2] += 1.0
    mask = np.array([False, False, True, True, True, True, True, True])
    later = with_points(later, "object", pts, visible=mask)
    assert P.rotation_angle(later, scene, "object") == pytest.approx(0.6, abs=1e-9)


def test_rotation_is_zero_when_unobservable_and_counts_must_match(scene) -> None:
    two = make_flow({"a": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]})
    assert P.rotation_angle(rotated(two, "a", 1.0, "z"), two, "a") == 0.0
    other = make_flow({"object": cluster((0.0, 0.0, 0.0), n=5)})
    with pytest.raises(ValueError, match="correspond"):
        P.rotation_angle(other, scene, "object")


# ---------------------------------------------------------------------------------------------------
# spread and visibility


def _gripper(opening: float, outlier: bool = False) -> np.ndarray:
    left = cluster((-opening / 2, 0.0, 0.0), n=10, radius=0.001, seed=1)
    right = cluster((opening / 2, 0.0, 0.0), n=10, radius=0.001, seed=2)
    pts = np.concatenate([left, right])
    if outlier:
        pts[0] = (0.0, 0.0, 1.0)
    return pts


def test_spread_tracks_the_finger_opening_and_is_robust() -> None:
    for opening in (0.02, 0.05, 0.08):
        assert P.spread(make_flow({"g": _gripper(opening)}), "g") == pytest.approx(opening, abs=0.004)
        assert P.spread(make_flow({"g": _gripper(opening, outlier=True)}), "g") == pytest.approx(opening, abs=0.004)
    assert P.spread(make_flow({"g": [[0.0, 0.0, 0.0]]}), "g") == 0.0
    with pytest.raises(ValueError, match="quantile"):
        P.spread(make_flow({"g": _gripper(0.05)}), "g", quantile=0.5)


def test_visible_fraction(scene) -> None:
    half = occluded(scene, "gripper", [True, False] * 4)
    assert P.visible_fraction(half, "gripper") == 0.5
    assert P.visible_fraction(scene, "gripper") == 1.0


def test_flow_primitives_are_finite_and_deterministic_under_random_occlusion() -> None:
    rng = np.random.default_rng(7)
    for _ in range(25):
        rois = {n: rng.normal(size=(int(rng.integers(1, 12)), 3)) for n in ("a", "b")}
        vis = {n: rng.random(len(p)) < 0.5 for n, p in rois.items()}
        o_0, o_t = make_flow(rois), make_flow({n: p + rng.normal(size=p.shape) for n, p in rois.items()}, vis)
        values = [
            P.distance(o_t, "a", "b"),
            P.horizontal_distance(o_t, "a", "b"),
            P.min_distance(o_t, "a", "b"),
            P.axis_offset(o_t, "a", "b", "y"),
            P.height_change(o_t, o_0, "a"),
            P.displacement_norm(o_t, o_0, "b"),
            P.rotation_angle(o_t, o_0, "a"),
            P.rotation_about_axis(o_t, o_0, "b", "z"),
            P.spread(o_t, "a"),
            P.visible_fraction(o_t, "b"),
        ]
        assert all(math.isfinite(v) for v in values)
        assert 0.0 <= values[6] <= math.pi
        assert values == [
            P.distance(o_t, "a", "b"),
            P.horizontal_distance(o_t, "a", "b"),
            P.min_distance(o_t, "a", "b"),
            P.axis_offset(o_t, "a", "b", "y"),
            P.height_change(o_t, o_0, "a"),
            P.displacement_norm(o_t, o_0, "b"),
            P.rotation_angle(o_t, o_0, "a"),
            P.rotation_about_axis(o_t, o_0, "b", "z"),
            P.spread(o_t, "a"),
            P.visible_fraction(o_t, "b"),
        ]


# ---------------------------------------------------------------------------------------------------
# scalar helpers


def test_clip_and_sigmoid() -> None:
    assert P.clip(1.5, 0.0, 1.0) == 1.0 and P.clip(-1.0, 0.0, 1.0) == 0.0 and P.clip(0.3, 0.0, 1.0) == 0.3
    with pytest.raises(ValueError):
        P.clip(0.0, 1.0, 0.0)
    assert P.sigmoid(0.0) == 0.5
    assert P.sigmoid(0.02, center=0.02, scale=0.005) == 0.5
    assert P.sigmoid(0.0, center=0.02, scale=-0.005) > 0.98  # flipped: small distances ⇒ ~1
    assert P.sigmoid(1000.0) == 1.0 and P.sigmoid(-1000.0) == pytest.approx(0.0, abs=1e-300)
    assert math.isfinite(P.sigmoid(-1e308))
    np.testing.assert_allclose(P.sigmoid(np.array([-1.0, 0.0, 1.0])), 1.0 / (1.0 + np.exp([1.0, 0.0, -1.0])))
    with pytest.raises(ValueError):
        P.sigmoid(0.0, scale=0.0)
    assert isinstance(P.sigmoid(0.1), float)


@pytest.mark.parametrize("kind", ["gaussian", "linear"])
def test_tolerance_is_one_inside_and_value_at_margin_at_the_margin(kind) -> None:
    assert P.tolerance(0.5, 0.0, 1.0, margin=0.2, sigmoid=kind) == 1.0
    assert P.tolerance(1.2, 0.0, 1.0, margin=0.2, sigmoid=kind) == pytest.approx(0.1)
    assert P.tolerance(-0.2, 0.0, 1.0, margin=0.2, sigmoid=kind, value_at_margin=0.3) == pytest.approx(0.3)
    far = P.tolerance(100.0, 0.0, 1.0, margin=0.2, sigmoid=kind)
    assert 0.0 <= far < 1e-6
    values = [P.tolerance(x, 0.0, 0.0, margin=1.0, sigmoid=kind) for x in np.linspace(0.0, 3.0, 31)]
    assert all(a >= b for a, b in itertools.pairwise(values))


def test_tolerance_edges() -> None:
    assert P.tolerance(0.3, 0.0, 0.2) == 0.0 and P.tolerance(0.1, 0.0, 0.2) == 1.0  # margin 0: indicator
    assert P.tolerance(2.2, 0.0, 1.0, margin=1.0, sigmoid="linear") == 0.0  # zero beyond margin / 0.9
    assert P.tolerance(-5.0, -np.inf, 0.0, margin=1.0) == 1.0  # one-sided
    np.testing.assert_allclose(P.tolerance(np.array([0.5, 1.2]), 0.0, 1.0, 0.2), [1.0, 0.1])
    for bad in (dict(lower=1.0, upper=0.0), dict(margin=-1.0), dict(value_at_margin=1.0), dict(sigmoid="cubic")):
        kwargs = dict(lower=0.0, upper=1.0, margin=0.1) | bad
        with pytest.raises(ValueError):
            P.tolerance(0.5, **kwargs)


def test_progress() -> None:
    assert P.progress(0.05, 0.0, 0.1) == pytest.approx(0.5)
    assert P.progress(0.2, 0.0, 0.1) == 1.0 and P.progress(-1.0, 0.0, 0.1) == 0.0
    assert P.progress(0.1, 0.3, 0.1) == 1.0  # decreasing quantity (a distance closing)
    assert P.progress(0.2, 0.3, 0.1) == pytest.approx(0.5)
    assert P.progress(0.7, 0.5, 0.5) == 1.0  # degenerate span: nothing left to do


def test_smooth_min_and_max_stay_within_the_values() -> None:
    vals = [0.2, 0.9, 0.5]
    for t in (1e-3, 0.05, 1.0, 100.0):
        assert 0.2 <= P.smooth_min(vals, t) <= P.smooth_max(vals, t) <= 0.9
    assert P.smooth_min(vals, 1e-4) == pytest.approx(0.2) and P.smooth_max(vals, 1e-4) == pytest.approx(0.9)
    assert P.smooth_min(vals, 0.0) == 0.2 and P.smooth_max(vals, 0.0) == 0.9
    assert P.smooth_min(vals, 0.1) < P.smooth_min(vals, 1.0)  # colder ⇒ closer to the minimum
    assert math.isfinite(P.smooth_max([1e300, -1e300], 1e-3))
    with pytest.raises(ValueError):
        P.smooth_min([], 0.1)
    with pytest.raises(ValueError):
        P.smooth_max([1.0], -1.0)


def test_stage_progress() -> None:
    assert P.stage_progress(0, 4, 0.0) == 0.0
    assert P.stage_progress(1, 4, 0.5) == pytest.approx(0.375)
    assert P.stage_progress(3, 4, 1.0) == 1.0
    assert P.stage_progress(1, 4, 7.0) == P.stage_progress(1, 4, 1.0) == 0.5  # within clipped
    assert P.stage_progress(9, 4, 1.0) == 1.0  # overall clipped
    ordered = [P.stage_progress(s, 3, w) for s in range(3) for w in (0.0, 0.5, 0.99)]
    assert ordered == sorted(ordered)
    with pytest.raises(ValueError):
        P.stage_progress(0, 0, 0.0)


# ---------------------------------------------------------------------------------------------------
# the registry the proposers see


def test_registry_lists_every_required_primitive_with_documentation() -> None:
    assert set(REQUIRED) <= set(PRIMITIVES)
    for name, fn in PRIMITIVES.items():
        assert fn.__name__ == name
        assert fn.__doc__ and len(fn.__doc__.strip()) > 40, name


def test_describe_primitives_renders_signatures_and_docs() -> None:
    text = describe_primitives()
    assert text == describe_primitives()
    for name in PRIMITIVES:
        assert f"\n{name}(" in text
    assert "centroid(o: MotionFlow, roi: str) -> np.ndarray" in text
    assert "tolerance(x: float, lower: float, upper: float, margin: float = 0.0, sigmoid: str = 'gaussian'" in text
    assert "Occlusion" in text and "metres" in text
