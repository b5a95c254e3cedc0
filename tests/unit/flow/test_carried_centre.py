"""The carried centre: the middle of an RoI's t = 0 extent moved by its points' displacements, so
which of its points are seen does not move it; re-seeded points vote only from when they appear; too few voters
keep it and flag it; a turning body carries it about where its middle goes."""

from __future__ import annotations

import numpy as np
import pytest

from flora.flow import FlowConfig, FlowGenerator
from flora.flow.carried_centre import CarriedCentre
from flora.flow.motion_flow import MotionFlow
from flora.potential.primitives import centroid, height_change
from tests.unit.flow.scene import K, slide_object, two_object_scene


def _peg(rng: np.random.Generator) -> np.ndarray:
    """Points on a 10 cm tall peg standing on the table (z = height)."""
    return np.column_stack([rng.uniform(-0.01, 0.01, 200), rng.uniform(-0.01, 0.01, 200), rng.uniform(0.0, 0.1, 200)])


def test_a_peg_sinking_into_its_hole_keeps_its_centre_where_the_visible_median_rises() -> None:
    rng = np.random.default_rng(0)
    peg = _peg(rng)
    seen = np.ones(len(peg), dtype=bool)
    centre = CarriedCentre.start(peg, seen)
    assert centre is not None
    np.testing.assert_allclose(centre.position, (np.percentile(peg, 5, axis=0) + np.percentile(peg, 95, axis=0)) / 2)
    lift = np.array([0.05, 0.0, 0.03])
    hidden = peg[:, 2] < 0.06  # its lower part is in the hole now
    now = peg + lift
    centre.update(now, ~hidden, np.zeros(len(peg), dtype=bool), min_visible=3)
    assert centre.visible
    np.testing.assert_allclose(centre.position - centre.centre0, lift, atol=1e-12)
    # The median of what is seen reads the peg 2 cm higher than it went.
    seen_rise = np.median(now[~hidden], axis=0)[2] - np.median(peg, axis=0)[2]
    assert seen_rise > lift[2] + 0.015


def test_a_reseeded_point_votes_from_where_it_appears() -> None:
    rng = np.random.default_rng(1)
    peg = _peg(rng)
    centre = CarriedCentre.start(peg, np.ones(len(peg), dtype=bool))
    step = np.array([0.0, 0.02, 0.0])
    fresh = np.zeros(len(peg), dtype=bool)
    fresh[:120] = True  # most slots hold new points, somewhere else on the peg, seen for the first time
    now = peg + step
    now[fresh] = _peg(rng)[:120] + step
    centre.update(now, np.ones(len(peg), dtype=bool), fresh, min_visible=3)
    np.testing.assert_allclose(centre.shift, step, atol=1e-12)
    centre.update(now + step, np.ones(len(peg), dtype=bool), np.zeros(len(peg), dtype=bool), min_visible=3)
    np.testing.assert_allclose(centre.shift, 2 * step, atol=1e-12)


def test_too_few_voters_keep_the_centre_and_flag_it() -> None:
    rng = np.random.default_rng(2)
    peg = _peg(rng)
    centre = CarriedCentre.start(peg, np.ones(len(peg), dtype=bool))
    centre.update(peg + 0.01, np.ones(len(peg), dtype=bool), np.zeros(len(peg), dtype=bool), min_visible=3)
    before = centre.position.copy()
    seen = np.zeros(len(peg), dtype=bool)
    seen[:2] = True
    centre.update(peg + 0.5, seen, np.zeros(len(peg), dtype=bool), min_visible=3)
    assert not centre.visible and np.array_equal(centre.position, before)
    assert CarriedCentre.start(peg, np.zeros(len(peg), dtype=bool)) is None


def test_the_centre_at_t0_is_the_middle_of_the_extent_not_where_most_points_are() -> None:
    # A camera that sees much of a box's top and a little of its side: the median leans to the top.
    rng = np.random.default_rng(5)
    top = np.column_stack([rng.uniform(-0.05, 0.05, 300), rng.uniform(-0.05, 0.05, 300), np.full(300, 0.1)])
    side = np.column_stack([np.full(60, 0.05), rng.uniform(-0.05, 0.05, 60), rng.uniform(0.0, 0.1, 60)])
    box = np.vstack([top, side])
    centre = CarriedCentre.start(box, np.ones(len(box), dtype=bool))
    assert np.median(box, axis=0)[2] == pytest.approx(0.1)  # 5 cm above the box's true middle
    assert abs(centre.position[2] - 0.05) < 0.02 and np.abs(centre.position[:2]).max() < 0.005


def test_a_lid_turning_about_its_hinge_carries_its_centre_about_where_the_middle_goes() -> None:
    rng = np.random.default_rng(3)
    lid = np.column_stack([rng.uniform(0.0, 0.1, 400), rng.uniform(-0.05, 0.05, 400), np.full(400, 0.05)])
    centre = CarriedCentre.start(lid, np.ones(len(lid), dtype=bool))
    angle = np.pi / 2  # opened upright about the hinge along y at x = 0
    rot = np.array([[np.cos(angle), 0.0, -np.sin(angle)], [0.0, 1.0, 0.0], [np.sin(angle), 0.0, np.cos(angle)]])
    hinge = np.array([0.0, 0.0, 0.05])
    now = (lid - hinge) @ rot.T + hinge
    centre.update(now, np.ones(len(lid), dtype=bool), np.zeros(len(lid), dtype=bool), min_visible=3)
    truth = rot @ (centre.centre0 - hinge) + hinge
    assert np.linalg.norm(centre.position - truth) < 0.005


def _turn_about_y(angle: float) -> np.ndarray:
    return np.array([[np.cos(angle), 0.0, -np.sin(angle)], [0.0, 1.0, 0.0], [np.sin(angle), 0.0, np.cos(angle)]])


def test_points_reseeded_on_a_turning_lever_are_carried_back_by_the_turn() -> None:
    # A lever 20 cm long swinging about its pivot at x = 0. After 45° most of its points are lost and
    # re-seeded on its outer half (where the camera sees it best now); then it swings to 90°, and the
    # centre must follow its middle.
    rng = np.random.default_rng(4)
    lever = np.column_stack([rng.uniform(0.0, 0.2, 300), rng.uniform(-0.02, 0.02, 300), rng.uniform(0.0, 0.02, 300)])
    seen = np.ones(len(lever), dtype=bool)
    none = np.zeros(len(lever), dtype=bool)

    def run(carry_by_shift_only: bool) -> float:
        centre = CarriedCentre.start(lever, seen)
        assert centre is not None
        now = lever @ _turn_about_y(np.pi / 4).T
        centre.update(now, seen, none, min_visible=3)
        reseeded = np.zeros(len(lever), dtype=bool)
        reseeded[:240] = True
        new_points = np.column_stack([rng.uniform(0.1, 0.2, 240), rng.uniform(-0.02, 0.02, 240),
                                      rng.uniform(0.0, 0.02, 240)])
        body = lever.copy()
        body[reseeded] = new_points  # where the new points sit on the lever at t = 0
        now = body @ _turn_about_y(np.pi / 4).T
        if carry_by_shift_only:  # version 6: the new points carried back by the shift, the median moves it
            centre.anchor[reseeded] = now[reseeded] - centre.shift
            now = body @ _turn_about_y(np.pi / 2).T
            centre.shift = np.median(now - centre.anchor, axis=0)
        else:
            centre.update(now, seen, reseeded, min_visible=3)
            centre.update(body @ _turn_about_y(np.pi / 2).T, seen, none, min_visible=3)
        truth = _turn_about_y(np.pi / 2) @ centre.centre0
        return float(np.linalg.norm(centre.position - truth))

    assert run(carry_by_shift_only=False) < 0.005
    assert run(carry_by_shift_only=True) > 0.02  # what version 6 did: its new points outvote the rest


def test_points_reseeded_on_a_sliding_object_are_anchored_by_its_shift_even_with_a_few_strays() -> None:
    rng = np.random.default_rng(6)
    peg = _peg(rng)
    seen = np.ones(len(peg), dtype=bool)
    centre = CarriedCentre.start(peg, seen)
    step = np.array([0.03, -0.01, 0.02])
    now = peg + step
    now[:15] += rng.uniform(-0.05, 0.05, (15, 3))  # points sliding over a finger
    reseeded = np.zeros(len(peg), dtype=bool)
    reseeded[100:150] = True
    now[reseeded] = _peg(rng)[:50] + step
    centre.update(now, seen, reseeded, min_visible=3)
    np.testing.assert_allclose(centre.anchor[reseeded], now[reseeded] - step, atol=2e-3)


def test_the_centroid_primitive_reads_the_carried_centre_and_falls_back_to_the_median() -> None:
    points = {"peg": np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.2]]), "hole": np.zeros((3, 3))}
    o_0 = MotionFlow.from_groups(points, centres={"peg": np.array([0.0, 0.0, 0.1])})
    o_t = MotionFlow.from_groups(points, centres={"peg": np.array([0.0, 0.0, 0.13])})
    np.testing.assert_allclose(centroid(o_t, "peg"), [0.0, 0.0, 0.13])
    np.testing.assert_allclose(centroid(o_t, "hole"), [0.0, 0.0, 0.0])  # a NaN row: the median
    assert height_change(o_t, o_0, "peg") == pytest.approx(0.03)
    with pytest.raises(ValueError, match="centres"):
        MotionFlow(o_t.names, o_t.counts, o_t.points, o_t.visible, centres=np.zeros((3, 3)))


def test_the_generators_flow_carries_each_rois_centre_with_the_roi() -> None:
    scene = two_object_scene()
    gen = FlowGenerator(scene.spec(), FlowConfig(points_per_roi=48))
    flow0 = gen.start(*scene.render(), K, 0)
    assert flow0.centres is not None and np.isfinite(flow0.centres).all()
    for name in flow0.names:  # at t = 0 the centre is the middle of the visible points' extent
        seen = flow0.roi_points(name, visible_only=True)
        middle = (np.percentile(seen, 5, axis=0) + np.percentile(seen, 95, axis=0)) / 2
        np.testing.assert_allclose(flow0.centre(name), middle)
    flow, moved = slide_object(gen, scene, "object")
    np.testing.assert_allclose(flow.centre("object") - flow0.centre("object"), moved, atol=2e-3)
    np.testing.assert_allclose(flow.centre("target"), flow0.centre("target"), atol=1e-3)
