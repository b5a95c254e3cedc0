"""The optimisation dataset D_demo (paper V-B): demonstration bags → motion flows → a train/val split.

A :class:`Demo` is one recorded episode as the reward learner sees it: the motion flow of every
frame (the only input a potential program gets), the sparse success signal, the frame stamps, and
— for simulated bags only — the simulator's true stage and progress (``/sim/ground_truth/state``),
which serve as *oracle* labels and for measuring label accuracy, never as an input of the reward.

Where the flow comes from, per bag:

1. a ``/flora/flow`` ``FlowState`` topic already in the bag (written by the tracker node online, or
   by ``flora flow extract`` offline) is used as it is;
2. otherwise the Flow-Generator runs on the bag's RealSense-style camera topics (colour, aligned
   depth, camera info) with the given RoI spec — the same code path as the online tracker node.

One bag is one episode (as ``flora sim record`` writes them); a bag with several START events is
refused. Bad input does not stop the others: :func:`load_demos` turns a per-bag failure (not MCAP,
truncated or corrupt, missing topics, RoIs the spec does not know, relocation failure) into a
warning that names the file and the reason, skips that bag, and refuses only when fewer than
``min_demos`` usable demonstrations remain (the paper learns from about five).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.learning.task_spec import TaskSpec

if TYPE_CHECKING:
    from flora.flow.generator import FlowConfig, FlowGenerator
    from flora.flow.roi import RoiSpec

__all__ = [
    "MIN_DEMOS",
    "DatasetError",
    "Demo",
    "DemoSet",
    "check_rois",
    "describe",
    "load_demo",
    "load_demos",
    "sample_and_hold",
    "split",
]

MIN_DEMOS = 3
"""Fewest usable demonstrations :func:`load_demos` accepts: with fewer, a 60/40 split leaves no
validation trajectory (or no training pair), and the outer loop could not select for generalisation."""


class DatasetError(ValueError):
    """A bag (or a set of bags) that cannot be used for learning; the message names the file(s)."""


@dataclass(frozen=True)
class Demo:
    """One demonstration episode: flows and success per frame, plus sim ground truth when recorded."""

    bag: Path
    """The bag it was read from (labels files and reports refer to it by ``bag.name``)."""
    flows: tuple[MotionFlow, ...]
    """o_0 … o_{T-1}; ``flows[0]`` is the episode's first frame (the programs' ``o_0``)."""
    successes: np.ndarray
    """(T,) bool: the sparse success signal at each frame (False where the bag has none)."""
    stamps_ns: np.ndarray
    """(T,) int64 header stamps of the frames (the source camera frames' stamps)."""
    oracle_stages: np.ndarray | None = None
    """(T,) int64 true stage index from ``/sim/ground_truth/state``; None outside the sim. ORACLE ONLY."""
    oracle_progress: np.ndarray | None = None
    """(T,) float true task progress in [0, 1] from the sim; None outside the sim. ORACLE ONLY."""
    flow_source: str = "bag"
    """``"bag"`` (FlowState topic) or ``"generator"`` (Flow-Generator run on the camera topics)."""
    metadata: dict[str, str] = field(default_factory=dict)
    """The bag's ``flora.episode`` metadata record when present (task, variant, seed, policy, ...)."""

    def __post_init__(self) -> None:
        t = len(self.flows)
        if t == 0:
            raise DatasetError(f"{self.bag}: no frames")
        for name in ("successes", "stamps_ns", "oracle_stages", "oracle_progress"):
            value = getattr(self, name)
            if value is not None and len(value) != t:
                raise DatasetError(f"{self.bag}: {name} has {len(value)} entries for {t} frames")

    @property
    def name(self) -> str:
        return self.bag.name

    @property
    def length(self) -> int:
        return len(self.flows)

    @property
    def succeeded(self) -> bool:
        return bool(np.any(self.successes))

    @property
    def first_success(self) -> int | None:
        """Index of the first frame with success, or None."""
        hits = np.flatnonzero(self.successes)
        return int(hits[0]) if len(hits) else None


@dataclass
class DemoSet:
    """What :func:`load_demos` produced: the usable demos and, per skipped bag, why it was skipped."""

    demos: list[Demo]
    skipped: list[tuple[Path, str]] = field(default_factory=list)


def sample_and_hold(stamps: np.ndarray, times: Sequence[int], values: Sequence[Any], default: Any) -> list[Any]:
    """For each frame stamp, the last value published at or before it (``default`` before the first)."""
    if not len(times):
        return [default] * len(stamps)
    order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
    t_sorted = np.asarray(times, dtype=np.int64)[order]
    idx = np.searchsorted(t_sorted, stamps, side="right") - 1
    return [values[order[i]] if i >= 0 else default for i in idx]


def check_rois(spec: TaskSpec, names: Sequence[str], where: str) -> None:
    """DatasetError unless every RoI the task spec lists is one the flow (or RoI spec) provides."""
    missing = [r for r in spec.rois if r not in names]
    if missing:
        raise DatasetError(
            f"{where}: the task spec {spec.task!r} lists RoIs {list(spec.rois)} but the flow has {list(names)} "
            f"(missing {missing}); make the spec's `rois` match the RoI spec the flow was made with"
        )


def load_demo(
    bag: str | Path,
    spec: TaskSpec,
    roi_spec: RoiSpec | None = None,
    flow_config: FlowConfig | None = None,
    prefer_bag_flow: bool = True,
    generator: FlowGenerator | None = None,
) -> Demo:
    """Read one bag into a :class:`Demo`; DatasetError naming the file on any problem.

    ``roi_spec`` is needed only when the bag has no ``/flora/flow`` topic (or ``prefer_bag_flow`` is
    False): the Flow-Generator then runs on the camera topics with it. ``generator`` replaces the
    default ``FlowGenerator(roi_spec, flow_config)`` (another relocator or tracker back end).
    """
    from flora.bags import BagError, BagReader
    from flora.robot.topics import CameraTopics, FloraTopics
    from flora_msgs_py import convert, sensors

    path = Path(bag)
    camera, flora_topics = CameraTopics(), FloraTopics()
    try:
        # strict: a truncated demonstration is an incomplete one (its stage labels and time axis
        # would be wrong), so it is refused with the reader's message rather than used in part.
        reader = BagReader(path, strict=True)
        topics = reader.topics()
        metadata = reader.metadata().get("flora.episode", {})
    except BagError as exc:
        raise DatasetError(str(exc)) from exc
    use_bag_flow = prefer_bag_flow and flora_topics.flow in topics
    if not use_bag_flow:
        needed = (camera.color, camera.depth, camera.camera_info)
        missing = [t for t in needed if t not in topics]
        if missing:
            raise DatasetError(
                f"{path}: no {flora_topics.flow} topic and no camera topic(s) {missing} to compute it from "
                f"(the bag has {sorted(topics)})"
            )
        if roi_spec is None and generator is None:
            raise DatasetError(
                f"{path}: has no {flora_topics.flow} topic; give a RoI spec (--roi-spec; make one with "
                "`flora roi from-sim` or `flora roi make`) to run the Flow-Generator on its camera topics"
            )
    wanted = {flora_topics.success, flora_topics.ground_truth, flora_topics.episode_event}
    wanted |= {flora_topics.flow} if use_bag_flow else {camera.color, camera.depth, camera.camera_info}
    flows_by_stamp: dict[int, MotionFlow] = {}
    color: dict[int, np.ndarray] = {}
    depth: dict[int, np.ndarray] = {}
    intrinsics: dict[str, float] | None = None
    success_t: list[int] = []
    success_v: list[bool] = []
    truth_t: list[int] = []
    truth_v: list[tuple[int, float]] = []
    starts = 0
    try:
        for m in reader.messages(wanted):
            if m.topic == flora_topics.episode_event:
                starts += int(int(m.msg.event) == convert.EPISODE_START)
            elif m.topic == flora_topics.flow:
                flows_by_stamp[m.stamp_ns] = convert.motion_flow_from_msg(m.msg)
            elif m.topic == camera.color:
                color[m.stamp_ns] = sensors.image_from_msg(m.msg)
            elif m.topic == camera.depth:
                depth[m.stamp_ns] = sensors.image_from_msg(m.msg)
            elif m.topic == camera.camera_info and intrinsics is None:
                intrinsics = sensors.intrinsics_from_camera_info(m.msg)
            elif m.topic == flora_topics.success:
                success_t.append(m.stamp_ns)
                success_v.append(bool(m.msg.success))
            elif m.topic == flora_topics.ground_truth:
                truth = convert.sim_ground_truth_from_msg(m.msg)
                truth_t.append(m.stamp_ns)
                truth_v.append((int(truth["stage"]), float(truth["progress"])))
    except (BagError, ValueError) as exc:
        raise DatasetError(f"{path}: {exc}" if str(path) not in str(exc) else str(exc)) from exc

    if starts > 1:
        # A demonstration is one episode: frames of several would run into each other (o_0, labels).
        raise DatasetError(f"{path}: holds {starts} episodes (EpisodeEvent START); give one episode per bag")
    if use_bag_flow:
        stamps = np.array(sorted(flows_by_stamp), dtype=np.int64)
        flows = [flows_by_stamp[s] for s in stamps]
        source = "bag"
    else:
        if generator is None:
            from flora.flow.generator import FlowGenerator

            assert roi_spec is not None  # checked above
            generator = FlowGenerator(roi_spec, flow_config)
        stamps, flows = _generate_flows(path, color, depth, intrinsics, generator)
        source = "generator"
    if not flows:
        raise DatasetError(f"{path}: no frames with a flow")
    check_rois(spec, flows[0].names, str(path))
    if any(f.names != flows[0].names for f in flows):
        raise DatasetError(f"{path}: the RoIs of the flow change within the episode")
    if use_bag_flow and not success_t and not truth_t:
        # A bag written by `flora flow extract` holds only the flow; its metadata names the recording
        # it came from, which has the success signal (and, in sim, the ground truth) of the same frames.
        source = reader.metadata().get("flora.flow_extract", {}).get("source")
        if source and Path(source).is_file() and Path(source).resolve() != path.resolve():
            success_t, success_v, truth_t, truth_v = _signals_from(Path(source))
    successes = np.array(sample_and_hold(stamps, success_t, success_v, False), dtype=bool)
    if not success_t:
        warnings.warn(f"{path}: no {flora_topics.success} topic; success taken as False throughout", stacklevel=2)
    oracle_stages = oracle_progress = None
    if truth_t:
        held = sample_and_hold(stamps, truth_t, truth_v, truth_v[int(np.argmin(truth_t))])
        oracle_stages = np.array([h[0] for h in held], dtype=np.int64)
        oracle_progress = np.array([h[1] for h in held], dtype=np.float64)
    return Demo(
        bag=path, flows=tuple(flows), successes=successes, stamps_ns=stamps, oracle_stages=oracle_stages,
        oracle_progress=oracle_progress, flow_source=source, metadata=dict(metadata),
    )


def _signals_from(path: Path) -> tuple[list[int], list[bool], list[int], list[tuple[int, float]]]:
    """Success and sim ground truth (stamps and values) from another bag; empty lists when unreadable."""
    from flora.bags import BagError, BagReader
    from flora.robot.topics import FloraTopics
    from flora_msgs_py import convert

    topics = FloraTopics()
    success_t: list[int] = []
    success_v: list[bool] = []
    truth_t: list[int] = []
    truth_v: list[tuple[int, float]] = []
    try:
        for m in BagReader(path, strict=True).messages({topics.success, topics.ground_truth}):
            if m.topic == topics.success:
                success_t.append(m.stamp_ns)
                success_v.append(bool(m.msg.success))
            else:
                truth = convert.sim_ground_truth_from_msg(m.msg)
                truth_t.append(m.stamp_ns)
                truth_v.append((int(truth["stage"]), float(truth["progress"])))
    except BagError as exc:
        warnings.warn(f"{path}: cannot read the success signal from it: {exc}", stacklevel=3)
        return [], [], [], []
    return success_t, success_v, truth_t, truth_v


def _generate_flows(
    path: Path,
    color: dict[int, np.ndarray],
    depth: dict[int, np.ndarray],
    intrinsics: dict[str, float] | None,
    generator: FlowGenerator,
) -> tuple[np.ndarray, list[MotionFlow]]:
    """The Flow-Generator over the frames that have both colour and depth, in stamp order."""
    from flora.flow.generator import FlowError, StaleFrameError
    from flora.flow.relocate import RelocationError

    if intrinsics is None:
        raise DatasetError(f"{path}: no camera info message")
    stamps = sorted(set(color) & set(depth))
    if not stamps:
        raise DatasetError(f"{path}: no colour frame has an aligned depth frame with the same stamp")
    kept: list[int] = []
    flows: list[MotionFlow] = []
    try:
        flows.append(generator.start(color[stamps[0]], depth[stamps[0]], intrinsics, stamps[0]))
        kept.append(stamps[0])
        for s in stamps[1:]:
            try:
                flows.append(generator.step(color[s], depth[s], s))
                kept.append(s)
            except StaleFrameError:
                continue  # cannot happen with sorted unique stamps; kept for bags written out of order
    except (FlowError, RelocationError) as exc:
        raise DatasetError(f"{path}: the Flow-Generator failed: {exc}") from exc
    except Exception as exc:  # e.g. no table plane or coincident frame anchors: this bag's problem, not the run's
        raise DatasetError(f"{path}: the Flow-Generator failed: {type(exc).__name__}: {exc}") from exc
    return np.array(kept, dtype=np.int64), flows


def load_demos(
    bags: Sequence[str | Path],
    spec: TaskSpec,
    roi_spec: RoiSpec | None = None,
    flow_config: FlowConfig | None = None,
    min_demos: int = MIN_DEMOS,
    on_skip: Callable[[Path, str], None] | None = None,
    progress: bool = False,
) -> DemoSet:
    """Every usable demo among ``bags``; a bag that fails is skipped with a warning naming it.

    Raises DatasetError when fewer than ``min_demos`` demos are usable (the message lists why each
    skipped bag was skipped), or when ``roi_spec`` does not provide the task spec's RoIs.
    """
    if roi_spec is not None:
        check_rois(spec, roi_spec.names, "the RoI spec")
    paths = [Path(b) for b in bags]
    if len(set(paths)) != len(paths):
        raise DatasetError("the same bag is given more than once")
    if len(paths) < min_demos:
        raise DatasetError(f"{len(paths)} bag(s) given; reward learning needs at least {min_demos} demonstrations")
    out = DemoSet(demos=[])
    iterator: Sequence[Path] = paths
    if progress:
        from tqdm import tqdm

        iterator = tqdm(paths, desc="reading demos", unit="bag")
    for path in iterator:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                demo = load_demo(path, spec, roi_spec, flow_config)
            for w in caught:
                warnings.warn(str(w.message), stacklevel=2)
        except DatasetError as exc:
            reason = str(exc)
            out.skipped.append((path, reason))
            if on_skip is not None:
                on_skip(path, reason)
            else:
                warnings.warn(f"skipping bag: {reason}", stacklevel=2)
            continue
        out.demos.append(demo)
    if len(out.demos) < min_demos:
        why = "".join(f"\n  {p.name}: {r}" for p, r in out.skipped)
        raise DatasetError(
            f"only {len(out.demos)} of {len(paths)} bag(s) are usable; reward learning needs at least "
            f"{min_demos} demonstrations{why}"
        )
    return out


def split(demos: Sequence[Demo], seed: int = 0, train_fraction: float = 0.6) -> tuple[list[Demo], list[Demo]]:
    """A 60/40 train/validation split by trajectory (paper V-B), shuffled with ``seed``.

    ``round(train_fraction · n)`` demos train, clamped so both sides hold at least one: 5 demos →
    3 train / 2 validation, 3 → 2 / 1. The order inside each side follows the input order.
    """
    n = len(demos)
    if n < 2:
        raise DatasetError(f"a train/validation split needs at least 2 demonstrations, got {n}")
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction}")
    n_train = min(max(round(train_fraction * n), 1), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    train_idx = sorted(order[:n_train].tolist())
    val_idx = sorted(order[n_train:].tolist())
    return [demos[i] for i in train_idx], [demos[i] for i in val_idx]


def describe(demos: Sequence[Demo]) -> str:
    """One line per demo: name, frames, success, flow source (for the CLI's log)."""
    lines = []
    for d in demos:
        extra = f", variant {d.metadata['variant']}" if d.metadata.get("variant") else ""
        lines.append(f"  {d.name}: {d.length} frames, success={d.succeeded}, flow from {d.flow_source}{extra}")
    return "\n".join(lines)
