"""The Flow-Generator on a synthetic RGB-D tabletop: the flow follows the objects in the canonical
frame, and bad input (missing depth, frames out of order, a lost RoI, a wrong reference) is
flagged, skipped or refused — never turned into made-up positions."""

from __future__ import annotations

import numpy as np
import pytest

from flora.flow import FlowConfig, FlowGenerator, RelocationError, StaleFrameError, roi_summaries
from flora.flow.roi import Box
from tests.unit.flow.scene import STEP_NS, BoxRelocator, K, object_centre_camera, texture, two_object_scene


def _start(scene, config: FlowConfig | None = None, relocator=None):
    gen = FlowGenerator(scene.spec(), config or FlowConfig(points_per_roi=24), relocator=relocator)
    rgb, depth = scene.render()
    return gen, gen.start(rgb, depth, K, 0)


def test_start_relocates_seeds_on_objects_and_builds_the_frame() -> None:
    scene = two_object_scene()
    gen, flow = _start(scene)
    assert flow.names == ("target", "object") and list(flow.counts) == [24, 24] and flow.visible.all()
    assert flow.canonical_frame_id == "canonical_target"
    # Every seed sits on an object's top face, not on the table: heights are the objects' heights.
    assert np.allclose(flow.roi_points("target")[:, 2], 0.08, atol=2e-3)
    assert np.allclose(flow.roi_points("object")[:, 2], 0.05, atol=2e-3)
    # The origin is the target's top centre, on the table; x points at the object's top centre.
    frame = gen.canonical_frame
    assert np.allclose(frame.to_canonical(object_centre_camera(scene.get("target")))[0], [0, 0, 0.08], atol=3e-3)
    obj = frame.to_canonical(object_centre_camera(scene.get("object")))[0]
    assert obj[0] > 0.1 and abs(obj[1]) < 3e-3 and obj[2] == pytest.approx(0.05, abs=2e-3)


def test_flow_follows_a_moving_object_in_metres() -> None:
    scene = two_object_scene()
    gen, flow0 = _start(scene)
    obj = scene.get("object")
    start_cam = object_centre_camera(obj)
    p0 = flow0.roi_points("object").copy()
    for t in range(1, 13):
        obj.u += 2  # whole pixels: the rendering itself adds no interpolation error
        obj.v -= 1
        flow = gen.step(*scene.render(), t * STEP_NS)
    moved = gen.canonical_frame.rotation.T @ (object_centre_camera(obj) - start_cam)  # true motion, canonical
    original = (gen.seeded_at[flow.counts[0] :] == 0) & flow.roi_visible("object")  # never re-seeded
    assert original.sum() >= 12
    displacement = flow.roi_points("object")[original] - p0[original]
    assert np.linalg.norm(np.median(displacement, axis=0) - moved) < 1.5e-3
    target = roi_summaries(flow)["target"]
    assert target.visible and np.allclose(target.centroid, roi_summaries(flow0)["target"].centroid, atol=1e-3)
    assert list(flow.counts) == [24, 24]  # fixed for the episode


def test_missing_depth_hides_points_and_keeps_their_last_position() -> None:
    scene = two_object_scene()
    gen, flow0 = _start(scene)
    obj = scene.get("object")
    hole = Box(obj.u, obj.v, obj.size / 2, obj.size)  # the left half of the object reads no depth
    flow = gen.step(*scene.render(holes=[hole]), STEP_NS)
    pts, vis = flow.roi_points("object"), flow.roi_visible("object")
    uv = gen.point_pixels[flow.counts[0] :]
    # Depth is read at the nearest pixel, or a neighbour on the same surface: a point within a
    # pixel of the hole's edge may still read a valid depth next to it.
    in_hole = hole.expanded(-1.5).contains(uv)
    clear = ~hole.expanded(1.5).contains(uv)
    assert in_hole.any() and not vis[in_hole].any() and vis[clear].all()
    assert np.isfinite(flow.points).all()
    assert np.allclose(pts[in_hole], flow0.roi_points("object")[in_hole])  # last known, not garbage


def test_frames_out_of_order_are_refused_and_change_nothing() -> None:
    scene = two_object_scene()
    gen, _ = _start(scene)
    gen.step(*scene.render(), 2 * STEP_NS)
    before = gen.point_camera_xyz
    with pytest.raises(StaleFrameError, match="not after"):
        gen.step(*scene.render(), STEP_NS)
    with pytest.raises(StaleFrameError):
        gen.step(*scene.render(), 2 * STEP_NS)  # a duplicate is stale too
    assert gen.step_index == 1 and np.array_equal(gen.point_camera_xyz, before)
    gen.step(*scene.render(), 3 * STEP_NS)
    assert gen.step_index == 2


def test_a_lost_roi_is_flagged_and_keeps_its_last_known_place() -> None:
    scene = two_object_scene()
    gen, flow0 = _start(scene)
    last = roi_summaries(flow0)["object"]
    for t in range(1, 5):
        flow = gen.step(*scene.render(hidden=("object",)), t * STEP_NS)  # the object is gone from view
    s = roi_summaries(flow)
    assert not s["object"].visible and s["object"].n_visible == 0
    assert np.allclose(s["object"].centroid, last.centroid, atol=1e-9)
    assert s["target"].visible


def test_lost_points_are_reseeded_inside_the_rois_current_extent() -> None:
    scene = two_object_scene()
    gen, _ = _start(scene, FlowConfig(points_per_roi=24, reseed_after=2))
    obj = scene.get("object")
    hole = Box(obj.u + obj.size / 2, obj.v, obj.size / 2, obj.size)
    gen.step(*scene.render(holes=[hole]), STEP_NS)
    assert len(gen.reseeded) == 0  # lost for one frame: not yet
    flow = gen.step(*scene.render(holes=[hole]), 2 * STEP_NS)
    reseeded = gen.reseeded
    assert len(reseeded) > 0 and (gen.seeded_at[reseeded] == 2).all()
    uv = gen.point_pixels[reseeded]
    assert Box(obj.u - 4, obj.v - 4, obj.size + 8, obj.size + 8).contains(uv).all()  # inside the object's extent
    assert not hole.contains(uv).any()  # on pixels that can be tracked now
    assert flow.visible[reseeded].all() and np.allclose(flow.points[reseeded, 2], 0.05, atol=2e-3)


def test_points_are_reseeded_even_where_fewer_pixels_are_free_than_points_were_lost() -> None:
    # A gripper closing on a peg: most of the RoI is covered, a strip of it still shows. The lost
    # points re-seed on what is free rather than waiting for room for all of them (which may never come).
    scene = two_object_scene()
    gen, _ = _start(scene, FlowConfig(points_per_roi=200, reseed_after=2))
    obj = scene.get("object")
    hole = Box(obj.u + 4, obj.v, obj.size - 4, obj.size)  # all but a 4 px strip (144 px) reads no depth
    for t in (1, 2):
        flow = gen.step(*scene.render(holes=[hole]), t * STEP_NS)
    reseeded = gen.reseeded[gen.reseeded >= flow.counts[0]]  # the object's
    assert len(reseeded) >= 50
    assert Box(obj.u - 1, obj.v - 1, 6, obj.size + 2).contains(gen.point_pixels[reseeded]).all()  # on the strip
    assert flow.roi_visible("object").sum() < 200  # not all of them: there is no room


def test_a_wholly_lost_gripper_is_searched_for_where_it_was_last_seen() -> None:
    # Every point of the tool RoI lost at once (all slid onto what it holds): without a search where
    # it was last seen, it would stay lost for the rest of the episode. Other RoIs only wait.
    scene = two_object_scene()
    gen, _ = _start(scene, FlowConfig(points_per_roi=24, reseed_after=2, tool_roi="object"))
    obj = scene.get("object")
    for t in (1, 2, 3):
        flow = gen.step(*scene.render(hidden=("object", "target")), t * STEP_NS)
    assert not roi_summaries(flow)["object"].visible
    obj.u += 1  # back in view, a pixel on
    for t in (4, 5, 6):
        flow = gen.step(*scene.render(), t * STEP_NS)
    assert flow.roi_visible("object")[:-1].sum() >= 12  # its tracked points, the tool point aside
    assert (gen.seeded_at[flow.counts[0]:flow.counts[0] + 24] > 0).sum() >= 12
    assert (gen.seeded_at[: flow.counts[0]] == 0).all()  # the target was never searched for


def test_a_reference_that_does_not_match_the_scene_raises() -> None:
    scene = two_object_scene()
    gen = FlowGenerator(scene.spec(), FlowConfig(points_per_roi=24))
    other = two_object_scene()
    for o in other.objects:
        o.tex = texture(o.tex.shape[:2], seed=o.seed + 50)  # same shapes, other objects
    with pytest.raises(RelocationError) as info:
        gen.start(*other.render(), K, 0)
    assert info.value.roi in ("target", "object") and "score" in str(info.value)
    assert not gen.started


def test_relocated_boxes_are_used_for_seeding() -> None:
    scene = two_object_scene()
    boxes = {o.name: o.box.expanded(2) for o in scene.objects}
    gen, flow = _start(scene, relocator=BoxRelocator(boxes))
    assert gen.rois["object"].method == "given"
    for name, box in boxes.items():
        n0 = 0 if name == "target" else flow.counts[0]
        assert box.contains(gen.point_pixels[n0 : n0 + flow.counts[list(flow.names).index(name)]]).all()


def test_episode_events_decide_which_frames_get_flow() -> None:
    from flora.flow import EpisodeFlow
    from flora.flow.episodes import EPISODE_END, EPISODE_START

    scene = two_object_scene()
    frames = EpisodeFlow(FlowGenerator(scene.spec(), FlowConfig(points_per_roi=8)))
    rgb, depth = scene.render()
    frames.on_event(EPISODE_START, 4, 2 * STEP_NS)
    assert frames.on_frame(rgb, depth, K, STEP_NS) is None  # before the episode's START
    first = frames.on_frame(rgb, depth, K, 2 * STEP_NS)
    assert first.started and first.episode == 4 and first.step == 0 and first.flow is not None
    frames.on_event(EPISODE_END, 4, 3 * STEP_NS)
    assert frames.on_frame(rgb, depth, K, 3 * STEP_NS).step == 1  # the END frame is the last one
    assert frames.on_frame(rgb, depth, K, 3 * STEP_NS).stale  # the same stamp again: refused
    assert frames.on_frame(rgb, depth, K, 4 * STEP_NS) is None  # after END nothing counts
    frames.on_event(EPISODE_START, 5, 5 * STEP_NS)
    late = frames.on_frame(rgb, depth, K, 5 * STEP_NS)
    assert late.started and late.episode == 5
    again = frames.on_frame(rgb, depth, K, 4 * STEP_NS + 1)
    assert again.stale and again.flow is None and "not after" in again.error


@pytest.mark.parametrize("fixed", [False, True], ids=["tracked", "fixed"])
def test_a_fixed_roi_keeps_its_first_points_and_centre_but_not_its_visibility(fixed: bool) -> None:
    # What the tracker sees of a fixture moves (its points slid onto an arm passing in front): a
    # fixed RoI stays where it was at t = 0, exactly; a tracked one follows what it sees.
    from dataclasses import replace

    scene = two_object_scene()
    spec = replace(scene.spec(), fixed=("target",) if fixed else ())
    gen = FlowGenerator(spec, FlowConfig(points_per_roi=24))
    flow0 = gen.start(*scene.render(), K, 0)
    target = scene.get("target")
    for t in range(1, 7):
        target.u += 2
        flow = gen.step(*scene.render(), t * STEP_NS)
    if fixed:
        np.testing.assert_array_equal(flow.roi_points("target"), flow0.roi_points("target"))
        np.testing.assert_array_equal(flow.centre("target"), flow0.centre("target"))
    else:
        assert np.linalg.norm(flow.centre("target") - flow0.centre("target")) > 5e-3
    assert flow.roi_visible("target").sum() >= 12
    flow = gen.step(*scene.render(hidden=("target",)), 7 * STEP_NS)
    assert not flow.roi_visible("target").any()  # hidden is hidden, fixed or not
    if fixed:
        np.testing.assert_array_equal(flow.roi_points("target"), flow0.roi_points("target"))


def test_the_tool_roi_cannot_be_fixed() -> None:
    from dataclasses import replace

    from flora.flow import FlowError

    spec = replace(two_object_scene().spec(), fixed=("object",))
    with pytest.raises(FlowError, match="tool RoI 'object' moves"):
        FlowGenerator(spec, FlowConfig(tool_roi="object"))
