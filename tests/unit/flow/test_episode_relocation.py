"""Relocation in one place, tracking in another: the roi node's core (EpisodeRelocation) finds the RoIs
on the frame the tracker's EpisodeFlow starts on, and a generator started from those RoIs — sent as
an RoiArray — gives the flow it would have computed relocating itself."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from flora.flow import FlowConfig, FlowGenerator
from flora.flow.episodes import EPISODE_END, EPISODE_START, EpisodeFlow, EpisodeRelocation
from flora.flow.generator import FlowError
from flora_msgs_py import convert
from tests.unit.flow.scene import STEP_NS, K, texture, two_object_scene

CONFIG = FlowConfig(points_per_roi=16)


def as_message(fields: Any) -> Any:
    """A fields dict as the attribute object rclpy or mcap would hand a reader."""
    if isinstance(fields, dict):
        return SimpleNamespace(**{k: as_message(v) for k, v in fields.items()})
    if isinstance(fields, list):
        return [as_message(v) for v in fields]
    return fields


def test_rois_relocated_elsewhere_give_the_same_flow_as_relocating_here() -> None:
    scene = two_object_scene()
    rgb, depth = scene.render()
    rois = FlowGenerator(scene.spec(), CONFIG).relocate(rgb, depth, K)
    sent = as_message(convert.roi_array_fields(
        list(rois), [[r.box.x, r.box.y, r.box.w, r.box.h] for r in rois.values()],
        [r.confidence for r in rois.values()], 0, 1, 0, methods=[r.method for r in rois.values()],
        masks=[r.mask for r in rois.values()]))
    received = convert.roi_locations_from_msg(sent)
    assert list(received) == list(rois) and all(received[n].method == rois[n].method for n in rois)
    own, given = FlowGenerator(scene.spec(), CONFIG), FlowGenerator(scene.spec(), CONFIG)
    flows = [own.start(rgb, depth, K, 0), given.start(rgb, depth, K, 0, rois=received)]
    obj = scene.get("object")
    obj.u += 3.0
    rgb1, depth1 = scene.render()
    flows += [own.step(rgb1, depth1, STEP_NS), given.step(rgb1, depth1, STEP_NS)]
    for a, b in (flows[:2], flows[2:]):
        np.testing.assert_allclose(a.points, b.points, atol=1e-4)
        assert (a.visible == b.visible).all() and list(a.counts) == list(b.counts)


def test_given_rois_must_cover_the_spec_and_fit_the_image() -> None:
    scene = two_object_scene()
    rgb, depth = scene.render()
    rois = FlowGenerator(scene.spec(), CONFIG).relocate(rgb, depth, K)
    gen = FlowGenerator(scene.spec(), CONFIG)
    with pytest.raises(FlowError, match="lack \\['object'\\]"):
        gen.start(rgb, depth, K, 0, rois={"target": rois["target"]})
    wrong = dict(rois, object=rois["object"].__class__(
        "object", rois["object"].box, 1.0, "given", None, mask=np.zeros((3, 3), bool)))
    with pytest.raises(FlowError, match="mask is"):
        gen.start(rgb, depth, K, 0, rois=wrong)
    assert not gen.started


def test_relocation_happens_on_the_frame_the_tracker_starts_on() -> None:
    scene = two_object_scene()
    rgb, depth = scene.render()
    relocation = EpisodeRelocation(FlowGenerator(scene.spec(), CONFIG))
    episodes = EpisodeFlow(FlowGenerator(scene.spec(), CONFIG), implicit_start=False)
    for consumer in (relocation, episodes):
        consumer.on_event(EPISODE_START, 7, 2 * STEP_NS + 1)
    assert relocation.on_frame(rgb, depth, K, 2 * STEP_NS) is None  # before START
    assert episodes.starting_episode(2 * STEP_NS) is None
    found = relocation.on_frame(rgb, depth, K, 3 * STEP_NS)
    assert found is not None and found.episode == 7 and found.stamp_ns == 3 * STEP_NS and found.error == ""
    assert episodes.starting_episode(3 * STEP_NS) == 7
    started = episodes.on_frame(rgb, depth, K, 3 * STEP_NS, rois=found.rois)
    assert started.started and started.episode == 7
    assert relocation.on_frame(rgb, depth, K, 4 * STEP_NS) is None  # once per episode
    relocation.on_event(EPISODE_END, 7, 5 * STEP_NS)
    assert relocation.on_frame(rgb, depth, K, 6 * STEP_NS) is None


def test_a_failed_relocation_is_an_outcome_and_the_tracker_skips_the_episode() -> None:
    scene = two_object_scene()
    relocation = EpisodeRelocation(FlowGenerator(scene.spec(), CONFIG))
    other = two_object_scene()
    for o in other.objects:
        o.tex = texture(o.tex.shape[:2], seed=o.seed + 50)  # same shapes, other objects
    rgb, depth = other.render()
    relocation.on_event(EPISODE_START, 2, 0)
    failed = relocation.on_frame(rgb, depth, K, 0)
    assert failed.rois is None and "RelocationError" in failed.error and "score" in failed.error
    episodes = EpisodeFlow(FlowGenerator(scene.spec(), CONFIG), implicit_start=False)
    episodes.on_event(EPISODE_START, 2, 0)
    skipped = episodes.fail_start(0, "no RoIs")
    assert skipped.episode == 2 and skipped.flow is None and skipped.error == "no RoIs"
    assert episodes.on_frame(rgb, depth, K, STEP_NS) is None  # the rest of the episode gets no flow
    with pytest.raises(ValueError, match="starts no episode"):
        episodes.fail_start(2 * STEP_NS, "again")
