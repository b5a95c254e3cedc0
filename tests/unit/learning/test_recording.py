"""The rerun recording of scored demos: one entity path per demo, a row per step for every series."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flora.artifact import RewardArtifact
from flora.bags import BagWriter
from flora.learning.recording import DemoRecording
from flora.potential import ParameterSpec, PotentialProgram
from flora.reward import score_episode
from flora.robot.topics import CameraTopics
from flora.viz import recorded_entities
from flora_msgs_py import sensors
from tests.unit.learning import synthetic

CARRY = """
def potential(o_t, o_0, theta):
    reach = progress(distance(o_t, "hand", "block"), distance(o_0, "hand", "block"), theta["goal"])
    carry = progress(distance(o_t, "block", "bin"), distance(o_0, "block", "bin"), theta["goal"])
    if distance(o_t, "hand", "block") > theta["goal"] + 0.03:
        return 0.5 * reach, 0
    return 0.5 + 0.5 * carry, 1
"""


def artifact() -> RewardArtifact:
    program = PotentialProgram("carry", CARRY, (ParameterSpec("goal", 0.0, 0.2, 0.03),))
    return RewardArtifact(program=program, theta={"goal": 0.03}, gamma=0.99, num_milestones=3, phi_max=1.0,
                          bonuses=0.25, roi_spec={"names": list(synthetic.ROIS)})


def _with_colour_bag(demo, path: Path, every: int = 2):
    """The demo, read from a bag that has a colour frame at every ``every``-th of its stamps."""
    with BagWriter(path) as bag:
        for t, stamp in enumerate(demo.stamps_ns):
            if t % every == 0:
                rgb = np.full((8, 8, 3), t, np.uint8)
                bag.write(CameraTopics().color, "sensor_msgs/msg/Image", sensors.rgb_image_fields(rgb, int(stamp), "c"),
                          int(stamp))
    return replace(demo, bag=path)


def test_two_demos_each_get_frames_points_and_series(tmp_path: Path) -> None:
    a = _with_colour_bag(synthetic.demo(0), tmp_path / "demo a.mcap")
    b = replace(synthetic.demo(1), oracle_progress=None)  # its bag does not exist: no frames, no failure
    art = artifact()
    scored = {d.name: score_episode(art, list(d.flows), list(d.successes)) for d in (a, b)}
    path = tmp_path / "rec" / "demos.rrd"
    with DemoRecording(path) as rec:
        ea = rec.add(a, scored[a.name], labels=a.oracle_stages)
        eb = rec.add(b, scored[b.name])
    assert (ea, eb) == ("demos/demo_a", "demos/synthetic_seed1")
    assert rec.frames_logged == (a.length + 1) // 2
    rows = recorded_entities(path)
    for entity, demo in ((ea, a), (eb, b)):
        n = len(scored[demo.name])
        assert n == demo.length  # the success is the last frame: scoring runs to the end
        for series in ("potential", "stage", "milestone", "shaped"):
            assert rows[f"/{entity}/reward/{series}"] == n
        assert rows[f"/{entity}/oracle/stage"] == demo.length
        assert rows[f"/{entity}/flow/points"] == demo.length + 1  # one per frame + the RoI names, once
    assert rows[f"/{ea}/camera/rgb"] == (a.length + 1) // 2
    assert rows[f"/{ea}/labels/stage"] == a.length and rows[f"/{ea}/oracle/progress"] == a.length
    assert not any(k.startswith(f"/{eb}/") and k.endswith(("camera/rgb", "labels/stage", "oracle/progress"))
                   for k in rows)


def test_same_bag_names_stay_apart_and_bad_labels_are_refused(tmp_path: Path) -> None:
    demo = synthetic.demo(2)
    rows = score_episode(artifact(), list(demo.flows), list(demo.successes))
    with DemoRecording(tmp_path / "r.rrd", frames=False) as rec:
        assert rec.add(demo, rows) == "demos/synthetic_seed2"
        assert rec.add(demo, rows) == "demos/synthetic_seed2_2"
        with pytest.raises(ValueError, match=f"3 stage labels for {demo.length} frames"):
            rec.add(demo, rows, labels=np.zeros(3))
    entities = recorded_entities(tmp_path / "r.rrd")
    assert entities["/demos/synthetic_seed2_2/reward/potential"] == len(rows)
    assert not any(k.startswith("/demos/synthetic_seed2_3") for k in entities)  # refused before logging
