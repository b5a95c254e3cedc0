"""``flora flow extract`` writes a bag that reward learning can use alone: flow plus the source's
success signal, episode events, sim ground truth and camera info (raw copies), optionally the images."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.bags import BagReader
from flora.cli import main
from flora.flow.replay import (
    CAMERA_INFO_TOPIC,
    COLOR_TOPIC,
    COPIED_TOPICS,
    DEPTH_TOPIC,
    EPISODE_TOPIC,
    FLOW_TOPIC,
    ROIS_TOPIC,
)
from flora.learning.dataset import load_demo
from flora.learning.task_spec import TaskSpec
from flora.robot.topics import FloraTopics

SIZE = 64


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One scripted box_open episode as `flora sim record` writes it, and the task's RoI spec."""
    from flora.flow.sim_support import reference_spec_from_sim
    from flora.sim.record import record_episodes

    d = tmp_path_factory.mktemp("extract")
    summary = record_episodes("box_open", "default", 1, 0, d / "demos", image_size=SIZE, progress=False)
    assert summary.successes == 1
    roi = reference_spec_from_sim("box_open", SIZE).save(d / "box_open.roi.yaml")
    return summary.bags[0], Path(roi)


def _extract(bag: Path, roi: Path, out: Path, *extra: str) -> int:
    return main(["flow", "extract", "--bag", str(bag), "--roi-spec", str(roi), "--out", str(out), *extra])


def test_extracted_bag_alone_gives_successes_and_oracle_stages(
    recorded: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source_in_fixture, roi = recorded
    source = tmp_path / source_in_fixture.name  # a copy this test may delete
    source.write_bytes(source_in_fixture.read_bytes())
    spec = TaskSpec.builtin("box_open")
    from flora.flow.roi import RoiSpec

    reference = load_demo(source, spec, RoiSpec.load(roi))  # the Flow-Generator on the source's camera topics
    assert reference.succeeded and reference.oracle_stages is not None

    out = tmp_path / "flow.mcap"
    assert _extract(source, roi, out) == 0
    printed = capsys.readouterr().out
    assert "copied from the source:" in printed and FloraTopics().success in printed

    # The copies are the source's messages byte for byte; the images stay behind without --with-images.
    topics = BagReader(out).topics()
    assert {FLOW_TOPIC, ROIS_TOPIC, *COPIED_TOPICS} <= set(topics)
    assert COLOR_TOPIC not in topics and DEPTH_TOPIC not in topics
    for topic in COPIED_TOPICS:
        src = [(m.log_time_ns, m.data) for m in BagReader(source).serialized([topic])]
        dst = [(m.log_time_ns, m.data) for m in BagReader(out).serialized([topic])]
        assert src and dst == src, topic
    assert BagReader(out).metadata()["flora.episode"]["task"] == "box_open"

    source.unlink()  # the extracted bag must not need it
    demo = load_demo(out, spec)
    assert demo.flow_source == "bag" and demo.length == reference.length
    np.testing.assert_array_equal(demo.stamps_ns, reference.stamps_ns)
    np.testing.assert_array_equal(demo.successes, reference.successes)
    np.testing.assert_array_equal(demo.oracle_stages, reference.oracle_stages)
    np.testing.assert_allclose(demo.oracle_progress, reference.oracle_progress)
    assert demo.succeeded and set(demo.oracle_stages.tolist()) == set(range(spec.num_stages))
    assert demo.metadata["task"] == "box_open" and demo.metadata["seed"] == "0"


def test_with_images_keeps_a_replayable_bag_in_recording_order(recorded: tuple[Path, Path], tmp_path: Path) -> None:
    source, roi = recorded
    out = tmp_path / "flow_images.mcap"
    assert _extract(source, roi, out, "--with-images") == 0
    topics = BagReader(out).topics()
    assert {COLOR_TOPIC, DEPTH_TOPIC, CAMERA_INFO_TOPIC, EPISODE_TOPIC} <= set(topics)
    n_color = sum(1 for _ in BagReader(source).serialized([COLOR_TOPIC]))
    assert sum(1 for _ in BagReader(out).serialized([COLOR_TOPIC])) == n_color
    # Copies are interleaved by log time: the START event comes before the first frame, END after the last.
    order = [m.topic for m in BagReader(out).serialized([EPISODE_TOPIC, COLOR_TOPIC, FLOW_TOPIC])]
    assert order[0] == EPISODE_TOPIC and order[-1] == EPISODE_TOPIC
    first_flow = order.index(FLOW_TOPIC)
    assert order.index(COLOR_TOPIC) < first_flow
    # So the output replays like the source: extracting it again gives the same flow frames.
    again = tmp_path / "again.mcap"
    assert _extract(out, roi, again) == 0
    flows = [m.stamp_ns for m in BagReader(out).messages([FLOW_TOPIC])]
    assert [m.stamp_ns for m in BagReader(again).messages([FLOW_TOPIC])] == flows and len(flows) == n_color


def test_extract_refuses_to_overwrite_its_input(recorded: tuple[Path, Path],
                                                capsys: pytest.CaptureFixture[str]) -> None:
    source, roi = recorded
    size = source.stat().st_size
    assert _extract(source, roi, source) == 2
    assert "must not be the input bag" in capsys.readouterr().err
    assert source.stat().st_size == size
