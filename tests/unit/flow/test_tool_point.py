"""The tool point: found on the RoI's lowest surface at t = 0, moved by the translation most of its
points agree on, never by a minority (a closing finger), and flagged when too few agree."""

from __future__ import annotations

import numpy as np
import pytest

from flora.flow import FlowConfig, FlowGenerator
from flora.flow.tool_point import ToolPoint
from tests.unit.flow.scene import K, object_centre_camera, slide_object, two_object_scene


def _hand(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A wrist block 20-30 cm up and two fingers reaching down to 10 cm (heights = z here)."""
    wrist = np.column_stack([rng.uniform(-0.04, 0.04, 300), rng.uniform(-0.04, 0.04, 300), rng.uniform(0.2, 0.3, 300)])
    along = np.tile(np.linspace(0.1, 0.2, 50), 2)  # both fingers alike: the tip is between them
    fingers = np.column_stack([np.repeat([-0.02, 0.02], 50), np.zeros(100), along])
    region = np.vstack([wrist, fingers])
    points = region[::16]  # tracked points all over the hand, both fingers included
    return region, points, np.ones(len(points), dtype=bool)


def test_the_tip_is_the_middle_of_the_lowest_surface_next_to_the_tracked_points() -> None:
    rng = np.random.default_rng(0)
    region, points, visible = _hand(rng)
    stray = np.array([[0.5, 0.5, 0.0]])  # something else low in the RoI's box, far from its points
    tool = ToolPoint.start(0, np.vstack([region, stray]), np.append(region[:, 2], 0.0), points, visible, band=0.01)
    assert tool is not None and tool.visible
    np.testing.assert_allclose(tool.position[:2], [0.0, 0.0], atol=1e-12)  # between the fingers
    assert 0.1 <= tool.position[2] <= 0.11  # in the lowest band


def test_the_tip_moves_with_the_majority_not_with_a_closing_finger() -> None:
    rng = np.random.default_rng(1)
    region, points, visible = _hand(rng)
    tool = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01)
    finger = points[:, 2] < 0.2
    assert 0 < finger.sum() < len(points) / 2
    step = np.array([0.01, -0.02, -0.03])
    moved = points + step
    moved[finger, 0] *= 0.2  # the fingers close: they move toward the middle, not with the hand
    tool.update(moved, visible, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    assert tool.visible
    np.testing.assert_allclose(tool.position - tool.tip0, step, atol=1e-9)


def test_too_few_agreeing_points_keep_the_tip_and_flag_it() -> None:
    rng = np.random.default_rng(2)
    region, points, visible = _hand(rng)
    tool = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01)
    tool.update(points + 0.01, visible, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    before = tool.position.copy()
    seen = np.zeros(len(points), dtype=bool)
    seen[:2] = True  # two points left in view: not enough to say where the RoI went
    tool.update(points + 0.5, seen, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    assert not tool.visible and np.array_equal(tool.position, before)


def test_a_reseeded_point_is_anchored_by_the_current_translation() -> None:
    rng = np.random.default_rng(3)
    region, points, visible = _hand(rng)
    tool = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01)
    step = np.array([0.0, 0.03, 0.0])
    now = points + step
    fresh = np.zeros(len(points), dtype=bool)
    fresh[0] = True
    now[0] = [0.3, 0.3, 0.3]  # a new point somewhere else on the hand, seen for the first time
    tool.update(now, visible, fresh, threshold=0.012, min_visible=3)
    np.testing.assert_allclose(tool.anchor[0], now[0] - step)
    tool.update(now + step, visible, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    np.testing.assert_allclose(tool.position - tool.tip0, 2 * step, atol=1e-9)


def test_no_surface_next_to_a_visible_point_means_no_tool_point() -> None:
    region = np.array([[1.0, 1.0, 0.1]])
    points = np.zeros((3, 3))
    assert ToolPoint.start(0, region, region[:, 2], points, np.ones(3, dtype=bool), band=0.01) is None
    assert ToolPoint.start(0, region, region[:, 2], points, np.zeros(3, dtype=bool), band=0.01) is None


def test_the_generator_adds_the_tool_point_after_its_roi_and_moves_it_with_the_roi() -> None:
    scene = two_object_scene()
    gen = FlowGenerator(scene.spec(), FlowConfig(points_per_roi=64, tool_roi="object"))
    flow0 = gen.start(*scene.render(), K, 0)
    # Enough points that the whole top is next to one (the tip is looked for there only).
    assert list(flow0.counts) == [64, 65] and gen.tool_point_index == 128
    obj = scene.get("object")
    top_centre = gen.canonical_frame.to_canonical(object_centre_camera(obj))[0]
    # A flat square: its lowest surface is its whole top, whose middle is the centre — to within a
    # pixel, 4.75 mm here (the box's edges decide the middle, and the relocated box may clip one).
    np.testing.assert_allclose(flow0.points[128], top_centre, atol=5e-3)
    flow, moved = slide_object(gen, scene, "object")
    assert flow.visible[128]
    np.testing.assert_allclose(flow.points[128] - flow0.points[128], moved, atol=2e-3)
    # Every per-point view of the generator lines up with the flow's points, the tool point included.
    assert len(gen.point_pixels) == len(gen.point_camera_xyz) == len(gen.seeded_at) == len(flow.points)
    centre_px = [obj.u + obj.size / 2 - 0.5, obj.v + obj.size / 2 - 0.5]
    np.testing.assert_allclose(gen.point_pixels[128], centre_px, atol=1.5)
    assert (gen.reseeded != 128).all()


def test_an_unknown_tool_roi_adds_nothing() -> None:
    scene = two_object_scene()
    gen = FlowGenerator(scene.spec(), FlowConfig(points_per_roi=24))  # the default names a "gripper"
    flow = gen.start(*scene.render(), K, 0)
    assert list(flow.counts) == [24, 24] and gen.tool_point_index is None


def test_a_bad_band_is_refused() -> None:
    with pytest.raises(ValueError, match="tool_band"):
        FlowConfig(tool_band=0.0)


def _turn_about_z(points: np.ndarray, angle: float, centre: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (points - centre) @ rot.T + centre


def test_a_wrist_turning_about_its_own_axis_leaves_the_tip_where_it_is() -> None:
    # Unscrewing: the wrist turns 0.25 rad a step about the vertical through the fingertips; its points
    # circle the axis. Translation alone reads that as the hand moving.
    rng = np.random.default_rng(4)
    region, points, visible = _hand(rng)
    turning = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01, axis=np.array([0.0, 0.0, 1.0]))
    sliding = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01)
    off_axis = points + np.array([0.03, 0.0, 0.0])  # the tracked points sit 3 cm beside the axis
    for tool in (turning, sliding):
        tool.anchor[:] = off_axis
    tip = turning.tip0.copy()
    for step in range(1, 9):
        now = _turn_about_z(off_axis, 0.25 * step, tip)
        for tool in (turning, sliding):
            tool.update(now, visible, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    assert turning.visible and abs(turning.turn - 2.0) < 1e-9
    np.testing.assert_allclose(turning.position, tip, atol=1e-9)
    assert np.linalg.norm(sliding.position - tip) > 0.02 or not sliding.visible


def test_a_turn_and_a_move_together_with_outliers() -> None:
    rng = np.random.default_rng(5)
    region, points, visible = _hand(rng)
    tool = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01, axis=np.array([0.0, 0.0, 1.0]))
    centre = np.array([0.01, -0.02, 0.25])
    move = np.array([0.02, 0.01, -0.01])
    now = _turn_about_z(points, 0.2, centre) + move
    wrong = rng.choice(len(points), len(points) // 4, replace=False)
    now[wrong] += rng.uniform(-0.1, 0.1, (len(wrong), 3))  # a quarter of the points lost their way
    tool.update(now, visible, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    assert tool.visible and abs(tool.turn - 0.2) < 1e-9
    np.testing.assert_allclose(tool.position, _turn_about_z(tool.tip0[None], 0.2, centre)[0] + move, atol=1e-9)
    # A new point is anchored in the RoI's t = 0 pose, so the next frame's fit uses it correctly.
    fresh = np.zeros(len(points), dtype=bool)
    fresh[wrong[0]] = True
    tool.update(now, visible, fresh, threshold=0.012, min_visible=3)
    np.testing.assert_allclose(tool.anchor[wrong[0]], _turn_about_z(now[wrong[0]][None] - move, -0.2, centre)[0],
                               atol=1e-9)


def test_points_too_close_together_cannot_claim_a_turn() -> None:
    # Three points a few millimetres apart: their turn is noise, so the tip only follows their translation.
    points = np.array([[0.0, 0.0, 0.3], [0.003, 0.0, 0.3], [0.0, 0.003, 0.3]])
    region = np.array([[0.0, 0.05, 0.1], [0.0, 0.05, 0.105]])
    tool = ToolPoint.start(0, region, region[:, 2], points, np.ones(3, dtype=bool), band=0.01, near=0.3,
                           axis=np.array([0.0, 0.0, 1.0]))
    now = _turn_about_z(points, 0.5, points.mean(axis=0)) + np.array([0.01, 0.0, 0.0])
    tool.update(now, np.ones(3, dtype=bool), np.zeros(3, dtype=bool), threshold=0.012, min_visible=3)
    assert tool.visible and tool.turn == 0.0


def test_a_hand_that_does_not_turn_reads_no_turn_through_noise_and_sliding_points() -> None:
    # Tracking noise (2 mm a frame) and points sliding slowly over the hand make small twists every
    # frame; the tip must not add them up into a turn.
    rng = np.random.default_rng(6)
    region, points, visible = _hand(rng)
    tool = ToolPoint.start(0, region, region[:, 2], points, visible, band=0.01, axis=np.array([0.0, 0.0, 1.0]))
    base = points.copy()
    sliding = rng.choice(len(points), 4, replace=False)
    centre = base[:, :2].mean(axis=0)
    tangent = np.column_stack([-(base[sliding, 1] - centre[1]), base[sliding, 0] - centre[0]])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    hand = np.zeros(3)
    for _ in range(150):
        hand += rng.normal(0.0, 0.004, 3)  # the hand wanders without turning
        base[sliding, :2] += 0.001 * tangent  # a millimetre a frame round the hand, always the same way
        seen = base + hand + rng.normal(0.0, 0.002, base.shape)
        tool.update(seen, visible, np.zeros(len(points), dtype=bool), threshold=0.012, min_visible=3)
    assert abs(tool.turn) < 0.05
    np.testing.assert_allclose(tool.position, tool.tip0 + hand, atol=0.01)



def test_the_generator_turns_the_tip_only_when_asked() -> None:
    scene = two_object_scene()
    for turns in (False, True):
        gen = FlowGenerator(scene.spec(), FlowConfig(points_per_roi=64, tool_roi="object", tool_turns=turns))
        gen.start(*scene.render(), K, 0)
        tool = gen._ep().tool
        assert tool is not None and (tool.axis is not None) == turns
