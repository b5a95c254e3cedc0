"""Rerun logging writes a recording file with the frames, RoI boxes and tracked points it was given."""

from __future__ import annotations

from pathlib import Path

from flora.flow import FlowConfig, FlowGenerator
from flora.viz import RerunLog, recorded_entities
from tests.unit.flow.scene import STEP_NS, K, two_object_scene


def test_a_recording_holds_frames_rois_and_points(tmp_path: Path) -> None:
    scene = two_object_scene()
    gen = FlowGenerator(scene.spec(), FlowConfig(points_per_roi=8))
    log = RerunLog(tmp_path / "viz" / "run.rrd")
    for i in range(3):
        rgb, depth = scene.render()
        flow = gen.start(rgb, depth, K, 0) if i == 0 else gen.step(rgb, depth, i * STEP_NS)
        log.frame(i * STEP_NS, rgb, depth)
        if i == 0:
            log.rois(0, gen.rois)
        log.flow(i * STEP_NS, flow, gen.point_pixels)
    log.close()
    rows = recorded_entities(tmp_path / "viz" / "run.rrd")
    assert rows["/camera/rgb"] == rows["/camera/depth"] == 3
    assert rows["/camera/rois"] == 1
    assert rows["/flow/points"] == rows["/camera/points"] == 3
