"""Offline replay: run the Flow-Generator over a recorded bag and write the flow to a new bag.

``flora flow extract`` is this module. It feeds the same :class:`FlowGenerator` the tracker node
uses, frame by frame in recording order, so a bag replayed offline gives the flow the live graph
would have published.

Input topics (RealSense driver names, see :mod:`flora.robot.topics`): colour
``/camera/camera/color/image_raw`` (rgb8/bgr8), aligned depth
``/camera/camera/aligned_depth_to_color/image_raw`` (32FC1 metres or 16UC1 millimetres) and
``/camera/camera/color/camera_info``; colour and depth are paired by header stamp (within
``sync_tolerance_ns``). Episodes come from ``/flora/episode_event``, read by
:class:`flora.flow.episodes.EpisodeFlow` exactly as the tracker node reads them; a bag without
events is one episode from its first frame.

Output: ``/flora/flow`` (``flora_msgs/FlowState``, one per frame, header stamp = the camera
frame's, header frame_id = the canonical frame) and ``/flora/rois`` (``flora_msgs/RoiArray``,
once per episode). An episode whose relocation fails is reported (with the RoI and its score)
and skipped — no flow is written for it; out-of-order frames are counted and skipped.

The output is self-contained for reward learning: the source bag's success signal, episode
events, sim ground truth and camera info (:data:`COPIED_TOPICS`; the colour and depth images too
with ``with_images``) are copied as they are stored (CDR bytes, not decoded and re-encoded),
each frame's flow written after the copies that precede that frame in the source, so the output
keeps the recording's order (a replay of it segments episodes as the source did), and its
metadata records (``flora.episode``: task, variant, seed …) are carried over. ``flora learn``
then needs only the output, not the source bag beside it.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flora.bags import BagMessage, BagReader, BagWriter
from flora.flow.episodes import EpisodeFlow
from flora.flow.generator import FlowConfig, FlowGenerator
from flora.flow.relocate import Relocator
from flora.flow.roi import RoiSpec
from flora.flow.tracker import PointTracker
from flora.robot.topics import CameraTopics, FloraTopics

log = logging.getLogger(__name__)

# One definition of the topic names, shared with the nodes, the sim and the recorder.
COLOR_TOPIC = CameraTopics().color
DEPTH_TOPIC = CameraTopics().depth
CAMERA_INFO_TOPIC = CameraTopics().camera_info
EPISODE_TOPIC = FloraTopics().episode_event
FLOW_TOPIC = FloraTopics().flow
ROIS_TOPIC = FloraTopics().rois
COPIED_TOPICS = (FloraTopics().success, EPISODE_TOPIC, FloraTopics().ground_truth, CAMERA_INFO_TOPIC)
"""Topics copied from the source bag to the output as they are (what learning needs beside the flow)."""
IMAGE_TOPICS = (COLOR_TOPIC, DEPTH_TOPIC)
"""Copied too with ``with_images`` (a bag that can be replayed, viewed or re-extracted)."""


@dataclass
class EpisodeReport:
    episode: int
    frames: int = 0
    stale_frames: int = 0
    error: str = ""  # why the episode produced no flow (relocation or start failure)
    relocation: dict[str, tuple[str, float]] = field(default_factory=dict)  # RoI -> (method, confidence)


@dataclass
class ExtractReport:
    """What ``extract_flow`` did: per episode, frames written and failures."""

    episodes: list[EpisodeReport] = field(default_factory=list)
    unpaired_frames: int = 0
    truncated_input: bool = False
    copied: dict[str, int] = field(default_factory=dict)  # source topic -> messages copied to the output

    @property
    def flows_written(self) -> int:
        return sum(e.frames for e in self.episodes)

    @property
    def failed(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.error]


@dataclass(frozen=True)
class _Frame:
    stamp_ns: int
    log_time_ns: int
    depth_log_time_ns: int
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: dict[str, Any]


def _frames_and_events(reader: BagReader, sync_tolerance_ns: int, report: ExtractReport) -> Iterator[Any]:
    """Colour/depth pairs (as ``_Frame``) and episode events (as ``BagMessage``), in bag order."""
    from flora_msgs_py.sensors import image_from_msg, intrinsics_from_camera_info

    colors: dict[int, BagMessage] = {}
    depths: dict[int, BagMessage] = {}
    intrinsics: dict[str, Any] | None = None

    def match(stamp: int, pool: dict[int, BagMessage]) -> int | None:
        if stamp in pool:
            return stamp
        near = [s for s in pool if abs(s - stamp) <= sync_tolerance_ns]
        return min(near, key=lambda s: abs(s - stamp)) if near else None

    # Pairs wait here until a camera_info has been seen (the driver may publish it just after the
    # images of the same frame); events wait behind them so the bag's order is kept.
    waiting: list[Any] = []

    def flush() -> Iterator[Any]:
        while waiting and (intrinsics is not None or isinstance(waiting[0], BagMessage)):
            item = waiting.pop(0)
            if isinstance(item, BagMessage):
                yield item
            else:
                color, depth = item
                yield _Frame(
                    color.stamp_ns,
                    color.log_time_ns,
                    depth.log_time_ns,
                    image_from_msg(color.msg),
                    image_from_msg(depth.msg),
                    intrinsics,
                )

    topics = [COLOR_TOPIC, DEPTH_TOPIC, CAMERA_INFO_TOPIC, EPISODE_TOPIC]
    for m in reader.messages(topics):
        if m.topic == EPISODE_TOPIC:
            waiting.append(m)
        elif m.topic == CAMERA_INFO_TOPIC:
            intrinsics = intrinsics_from_camera_info(m.msg)
        else:
            mine, other = (colors, depths) if m.topic == COLOR_TOPIC else (depths, colors)
            partner = match(m.stamp_ns, other)
            if partner is None:
                mine[m.stamp_ns] = m
            else:
                pair = other.pop(partner)
                color, depth = (m, pair) if m.topic == COLOR_TOPIC else (pair, m)
                # Anything older than this pair will never be paired now: count it and let it go.
                for pool in (colors, depths):
                    for s in [s for s in pool if s < color.stamp_ns - sync_tolerance_ns]:
                        del pool[s]
                        report.unpaired_frames += 1
                waiting.append((color, depth))
        yield from flush()
    if intrinsics is None and any(not isinstance(w, BagMessage) for w in waiting):
        log.warning("no camera_info in the bag: %d frames skipped", len(waiting))
    report.unpaired_frames += len(colors) + len(depths) + sum(not isinstance(w, BagMessage) for w in waiting)


def extract_flow(
    bag: str | Path,
    spec: RoiSpec,
    out: str | Path,
    config: FlowConfig | None = None,
    relocator: Relocator | None = None,
    tracker: PointTracker | None = None,
    sync_tolerance_ns: int = 5_000_000,
    with_images: bool = False,
) -> ExtractReport:
    """Replay ``bag`` through a :class:`FlowGenerator` built from ``spec``; write the flow to ``out``,
    with the source's :data:`COPIED_TOPICS` (and :data:`IMAGE_TOPICS` when ``with_images``) copied."""
    from flora_msgs_py.convert import flow_state_fields, roi_array_fields

    if Path(out).resolve() == Path(bag).resolve():
        raise ValueError(f"{out}: the output bag must not be the input bag")
    reader = BagReader(bag)
    report = ExtractReport()
    generator = FlowGenerator(spec, config, relocator=relocator, tracker=tracker)
    episodes = EpisodeFlow(generator)
    current: EpisodeReport | None = None
    metadata: dict[str, dict[str, str]] = {
        name: record for name, record in reader.metadata().items() if name != "flora.flow_extract"}
    copied_topics = COPIED_TOPICS + (IMAGE_TOPICS if with_images else ())
    metadata["flora.flow_extract"] = {"source": str(bag), "task": spec.task, "rois": ",".join(spec.names),
                                      "copied_topics": ",".join(copied_topics)}
    # A second pass over the source yields the copies as stored (CDR bytes). Before a frame's flow is
    # written, everything up to that frame's colour and depth messages in the source is copied, so the
    # output keeps the recording's order (a START before the first flow, an END after the last).
    copies = BagReader(bag).serialized(set(copied_topics) | set(IMAGE_TOPICS))
    pending = next(copies, None)

    def copy_through(frame: _Frame | None) -> None:
        """Copy up to and including ``frame``'s colour and depth messages (everything left for None)."""
        nonlocal pending
        need = None if frame is None else {(COLOR_TOPIC, frame.log_time_ns), (DEPTH_TOPIC, frame.depth_log_time_ns)}
        while pending is not None and (need is None or need):
            if pending.topic in copied_topics:
                writer.write_serialized(pending.topic, pending.type_name, pending.data, pending.log_time_ns)
                report.copied[pending.topic] = report.copied.get(pending.topic, 0) + 1
            if need is not None:
                need.discard((pending.topic, pending.log_time_ns))
            pending = next(copies, None)

    try:
        with BagWriter(out, metadata=metadata) as writer:
            for item in _frames_and_events(reader, sync_tolerance_ns, report):
                if isinstance(item, BagMessage):
                    episodes.on_event(int(item.msg.event), int(item.msg.episode), item.stamp_ns)
                    continue
                copy_through(item)
                outcome = episodes.on_frame(item.rgb, item.depth, item.intrinsics, item.stamp_ns)
                if outcome is None:
                    continue
                if outcome.started or (outcome.error and not outcome.stale):
                    current = EpisodeReport(episode=outcome.episode)
                    report.episodes.append(current)
                if outcome.stale:
                    current.stale_frames += 1
                    log.warning("episode %d: %s", outcome.episode, outcome.error)
                    continue
                if outcome.error:
                    current.error = outcome.error
                    log.error("episode %d: no flow (%s)", outcome.episode, outcome.error)
                    continue
                if outcome.started:
                    rois = generator.rois
                    current.relocation = {n: (r.method, r.confidence) for n, r in rois.items()}
                    boxes = np.array([[r.box.x, r.box.y, r.box.w, r.box.h] for r in rois.values()])
                    writer.write(
                        ROIS_TOPIC,
                        "flora_msgs/msg/RoiArray",
                        roi_array_fields(
                            list(rois), boxes, [r.confidence for r in rois.values()], item.stamp_ns, outcome.episode, 0
                        ),
                        item.log_time_ns,
                    )
                writer.write(
                    FLOW_TOPIC,
                    "flora_msgs/msg/FlowState",
                    flow_state_fields(
                        outcome.flow,
                        item.stamp_ns,
                        outcome.episode,
                        outcome.step,
                        frame_id=outcome.flow.canonical_frame_id,
                    ),
                    item.log_time_ns,
                )
                current.frames += 1
            copy_through(None)
    finally:
        copies.close()  # the second pass's file handle
    report.truncated_input = reader.truncated
    return report
