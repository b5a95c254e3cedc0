"""``tracker``: RgbdFrame + EpisodeEvent → FlowState per frame (and RoiArray on each episode's first frame).

It drives :class:`flora.flow.episodes.EpisodeFlow` around a :class:`flora.flow.generator.FlowGenerator`
— exactly what ``flora flow extract`` does on a bag — so live and replayed flows agree. On an
episode's first frame the generator relocates the spec's RoIs (failing loudly, logged with the RoI
and its score), seeds keypoints and builds the canonical frame; every later frame is tracked.

Events and frames travel on different topics: a START can arrive after the first frame of its
episode. Frames that fell outside any episode are kept briefly and replayed when a START covering
them arrives, so the first frame is never lost (in lockstep the sim would wait for it forever). A
frame first taken as the end of the previous episode is published again under the new one;
consumers go by the ``episode`` counter and drop the stale copy.

RoI source: with ``roi_source: self`` (default) the tracker relocates on each episode's first
frame and publishes the RoiArray. With ``roi_source: topic`` the ``roi`` node relocates and the
tracker takes its RoiArray (matched by ``episode``) and starts the generator from those RoIs on
the same frame; frames wait (at most ``roi_wait_frames``; later ones are dropped, the episode's first
frame is kept) until the RoiArray arrives. An RoiArray
without RoIs is the roi node's "relocation failed": the episode is skipped. RoIs relocated on a
later frame than the tracker's first (the roi node missed frames) start the episode on that later
frame; RoIs from an earlier frame are used with a warning. An RoiArray for a newer episode than any
START heard here, relocated on a frame the tracker still has, starts that episode there (with a
warning): the roi node heard a START this node missed (a volatile event published before this
node's subscription had matched the publisher, which a loaded machine makes likely); that START,
if it comes later, is then ignored rather than starting the episode twice.

Rerun: ``rerun`` names an .rrd file to log each frame, the RoIs and the tracked points to.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.flow.generator import FlowConfig
from flora.robot.topics import FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, episode_event_qos, run_node
from flora_nodes.roi import make_relocator, roi_qos

REPLAY_FRAMES = 30  # recent frames kept for a START that arrives after them


@dataclass(frozen=True)
class TrackerNodeConfig:
    """Parameters of the ``tracker`` node (``flow.*`` are the Flow-Generator's, see FlowConfig)."""

    roi_spec: str = ""  # path of the task's RoI spec (flora roi from-sim / make)
    relocator: str = "sift"  # "sift" or "dinov2" (roi_source: self)
    dino_weights: str = ""  # local DINOv2 weights directory for relocator=dinov2
    roi_source: str = "self"  # "self": relocate here; "topic": take the roi node's RoiArray
    roi_wait_frames: int = 90  # roi_source topic: frames held while an episode's RoiArray is awaited
    rerun: str = ""  # path of an .rrd file to log frames, RoIs and tracked points to (empty: off)
    # Frames the RgbdFrame subscription queues: an episode's first frame (relocation, seeding) takes
    # far longer than a frame period, and the frames behind it must wait, not be overwritten.
    queue_depth: int = 100
    flow: FlowConfig = field(default_factory=FlowConfig)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.roi_source not in ("self", "topic"):
            raise ValueError(f"roi_source must be 'self' or 'topic', got {self.roi_source!r}")
        if self.roi_wait_frames < 1 or self.queue_depth < 1:
            raise ValueError(f"roi_wait_frames and queue_depth must be >= 1, got {self.roi_wait_frames}, "
                             f"{self.queue_depth}")


class TrackerNode(Node):
    def __init__(self) -> None:
        super().__init__("tracker")
        from flora_msgs.msg import EpisodeEvent, FlowState, RgbdFrame, RoiArray

        from flora.flow.episodes import EpisodeFlow
        from flora.flow.generator import FlowGenerator
        from flora.flow.roi import RoiSpec

        self.cfg = declare_dataclass_parameters(self, TrackerNodeConfig)
        if not self.cfg.roi_spec:
            raise ValueError("parameter 'roi_spec' (path of the task's RoI spec) is required")
        relocator = make_relocator(self.cfg.relocator, self.cfg.dino_weights) if self.cfg.roi_source == "self" \
            else None
        spec = RoiSpec.load(self.cfg.roi_spec)
        self.episodes = EpisodeFlow(FlowGenerator(spec, self.cfg.flow, relocator), implicit_start=False)
        # Topic mode keeps as many recent frames as it would hold for an RoiArray: one for a START this
        # node missed (see the module docstring) comes after the roi node's relocation.
        self.recent: deque = deque(maxlen=max(REPLAY_FRAMES, self.cfg.roi_wait_frames)
                                   if self.cfg.roi_source == "topic" else REPLAY_FRAMES)
        self.first_stamp: int | None = None  # of the first frame this node received
        self.held: deque = deque()  # roi_source topic: frames waiting for their episode's RoiArray
        self.given: dict[int, tuple[int, dict | None]] = {}  # episode → (stamp, RoIs; None: relocation failed)
        self.latest_start: int | None = None  # the newest episode started, by its START or its RoiArray
        self.started_by_rois: set[int] = set()  # episodes whose START was not heard before their RoiArray
        self.frames = 0
        self.failures = 0
        self.viz = None
        if self.cfg.rerun:
            from flora.viz import RerunLog

            self.viz = RerunLog(self.cfg.rerun, "flora_tracker")
        qos = QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_flow = self.create_publisher(FlowState, self.cfg.flora.flow, qos)
        self.pub_rois = None
        if self.cfg.roi_source == "self":
            self.pub_rois = self.create_publisher(RoiArray, self.cfg.flora.rois, qos)
        else:
            self.create_subscription(RoiArray, self.cfg.flora.rois, self.on_rois, roi_qos(8))
        self.create_subscription(RgbdFrame, self.cfg.flora.rgbd, self.on_frame,
                                 QoSProfile(depth=self.cfg.queue_depth, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(EpisodeEvent, self.cfg.flora.episode_event, self.on_event, episode_event_qos())
        source = f"{self.cfg.relocator} relocation" if self.cfg.roi_source == "self" else \
            f"RoIs from {self.cfg.flora.rois}"
        self.get_logger().info(f"RoI spec {self.cfg.roi_spec} ({', '.join(spec.names)}), {source}; "
                               f"{self.cfg.flora.rgbd} → {self.cfg.flora.flow}")

    def on_event(self, msg) -> None:
        stamp, episode = convert.stamp_ns_of(msg), int(msg.episode)
        if msg.event == convert.EPISODE_START and episode in self.started_by_rois:
            self.get_logger().info(f"episode {episode}: its START came after its RoiArray, which started it")
            return
        if msg.event != convert.EPISODE_START:
            self.episodes.on_event(msg.event, episode, stamp)
            return
        self.start_episode(episode, stamp)

    def start_episode(self, episode: int, stamp: int) -> None:
        self.episodes.on_event(convert.EPISODE_START, episode, stamp)
        self.latest_start = episode if self.latest_start is None else max(self.latest_start, episode)
        # Frames of this episode that arrived before its START went nowhere or into the old
        # episode (or wait for an older episode's RoIs, which can no longer start): run them
        # again, now as the new episode's first frames.
        held = list(self.held)
        self.held.clear()
        dropped = sum(convert.stamp_ns_of(m) < stamp for m in held)
        if dropped:
            self.get_logger().error(f"episode {episode} started while {dropped} frames still waited for an "
                                    "earlier episode's RoIs: those frames are dropped")
        late = {id(m): m for m in [*self.recent, *held] if convert.stamp_ns_of(m) >= stamp}
        self.recent.clear()
        for frame in sorted(late.values(), key=convert.stamp_ns_of):
            self.process(frame)

    def start_missed(self, episode: int, stamp: int) -> bool:
        """An RoiArray of a newer episode than any START heard, relocated on a frame still here."""
        if self.latest_start is not None and episode <= self.latest_start:
            return False
        if any(convert.stamp_ns_of(m) == stamp for m in [*self.recent, *self.held]):
            return True
        if self.first_stamp is not None and stamp >= self.first_stamp:  # not an old, latched RoiArray
            self.get_logger().error(f"episode {episode}: no START heard, and frame {stamp}, where the roi node "
                                    "relocated, is no longer kept: the episode is skipped here")
        return False

    def on_rois(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        try:
            rois = convert.roi_locations_from_msg(msg) if len(msg.names) else None
        except ValueError as exc:
            self.get_logger().error(f"RoiArray of episode {msg.episode}: {exc}; treated as a failed relocation")
            rois = None
        self.given[int(msg.episode)] = (stamp, rois)
        for old in sorted(self.given)[:-8]:  # a few recent episodes are enough
            del self.given[old]
        episode = int(msg.episode)
        if self.start_missed(episode, stamp):
            self.get_logger().warning(f"episode {episode}: no START heard; it starts on frame {stamp}, where the roi "
                                      "node relocated")
            self.started_by_rois.add(episode)
            for old in sorted(self.started_by_rois)[:-8]:
                self.started_by_rois.discard(old)
            self.start_episode(episode, stamp)
            return
        held = list(self.held)
        self.held.clear()
        for frame in held:  # in arrival order; a frame of a later episode may be held again
            self.process(frame)

    def on_frame(self, msg) -> None:
        if self.first_stamp is None:
            self.first_stamp = convert.stamp_ns_of(msg)
        self.recent.append(msg)
        self.process(msg)

    def process(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        rois = None
        if self.cfg.roi_source == "topic":
            if self.held:  # keep the order: nothing overtakes a frame that waits
                self.hold(msg)
                return
            episode = self.episodes.starting_episode(stamp)
            if episode is not None:
                if episode not in self.given:
                    self.hold(msg)
                    return
                rois_stamp, rois = self.given[episode]
                if rois is None:
                    self.failures += 1
                    outcome = self.episodes.fail_start(stamp, "the roi node could not relocate the RoIs")
                    self.get_logger().error(f"episode {outcome.episode} frame {stamp}: {outcome.error}; "
                                            "episode skipped")
                    return
                if rois_stamp > stamp:  # the roi node started this episode on a later frame: so do we
                    self.get_logger().warning(f"episode {episode}: frame {stamp} dropped, the RoIs were relocated "
                                              f"on the later frame {rois_stamp}")
                    return
                if rois_stamp < stamp:
                    self.get_logger().warning(f"episode {episode}: RoIs were relocated on frame {rois_stamp}, "
                                              f"the episode starts here on frame {stamp}")
        try:
            rgb = sensors.image_from_msg(msg.color)
            depth = sensors.image_from_msg(msg.depth)
            intrinsics = sensors.intrinsics_from_camera_info(msg.camera_info)
        except ValueError as exc:
            self.get_logger().error(f"frame {stamp}: {exc}; skipped")
            return
        outcome = self.episodes.on_frame(rgb, depth, intrinsics, stamp, rois=rois)
        if outcome is None:
            return
        if outcome.error:
            self.failures += 1
            level = self.get_logger().warning if outcome.stale else self.get_logger().error
            level(f"episode {outcome.episode} frame {stamp}: {outcome.error}")
            return
        self.frames += 1
        if outcome.started:
            rois = self.episodes.generator.rois
            if self.pub_rois is not None:
                self.pub_rois.publish(convert.to_ros("flora_msgs/msg/RoiArray", convert.roi_array_fields(
                    list(rois), [[r.box.x, r.box.y, r.box.w, r.box.h] for r in rois.values()],
                    [r.confidence for r in rois.values()], stamp, outcome.episode, 0,
                    methods=[r.method for r in rois.values()], masks=[r.mask for r in rois.values()])))
            self.get_logger().info(f"episode {outcome.episode}: {'relocated' if self.pub_rois else 'given'} "
                                   + ", ".join(f"{n} ({r.method}, {r.confidence:.2f})" for n, r in rois.items()))
        self.pub_flow.publish(convert.to_ros("flora_msgs/msg/FlowState", convert.flow_state_fields(
            outcome.flow, stamp, outcome.episode, outcome.step, frame_id=outcome.flow.canonical_frame_id)))
        if self.viz is not None:
            try:
                self.viz.frame(stamp, rgb)
                if outcome.started:
                    self.viz.rois(stamp, self.episodes.generator.rois)
                self.viz.flow(stamp, outcome.flow, self.episodes.generator.point_pixels)
            except Exception as exc:  # logging must never stop tracking
                self.get_logger().warning(f"rerun logging failed: {exc}")

    def hold(self, msg) -> None:
        """Keep a frame until its episode's RoiArray arrives; when too many wait, the newest is dropped.

        The oldest held frame is the episode's first, the one its RoIs are relocated on: dropping it
        (as this did before) lost the whole episode once the RoIs came, where dropping the newest costs
        a gap in the tracks."""
        if self.held and len(self.held) >= max(self.cfg.roi_wait_frames, 1):
            self.failures += 1
            self.get_logger().error(f"no RoiArray for the episode starting at frame "
                                    f"{convert.stamp_ns_of(self.held[0])} after {len(self.held)} frames: frame "
                                    f"{convert.stamp_ns_of(msg)} dropped (is the roi node up?)",
                                    throttle_duration_sec=2.0)
            return
        self.held.append(msg)

    def close(self) -> None:
        if self.viz is not None:
            self.viz.close()


def main() -> int:
    return run_node(TrackerNode)


if __name__ == "__main__":
    raise SystemExit(main())
