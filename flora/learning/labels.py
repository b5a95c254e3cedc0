"""Per-step stage labels μ_t for the demonstrations (paper V-B), from four sources.

The surrogate's stage-alignment term C_stage compares a program's predicted stage with these
labels, and the symbolic proposer picks its per-stage features from the labelled segments.

``heuristic`` (default; works anywhere, no model)
    Segments each demo by *flow events* into the task spec's ordered subtasks. When a demo
    reports success and the spec's last subtask is the success state (``done_stage``; the
    built-in specs end so), the last stage starts at the first success frame. The frames before
    it are cut into the remaining stages where the motion changes regime: every RoI's
    displacement from its first-frame position and every pairwise RoI distance, each scaled to
    its range, are fitted piecewise-linearly in time with the fewest squared residuals (dynamic
    programming), so each boundary sits where some RoI starts, stops or turns — the gripper
    arriving at the object, the object starting to move, the object starting to descend.

    A line fit alone splits at the wrong kink when a stage holds several motion regimes (carrying
    a peg is lift, traverse, align; each fits a line of its own, and three pieces for three stages
    land one boundary mid-carry). So each boundary also pays for the motion *at* it: a demonstrator
    (a person, a teleoperator, a scripted policy) finishes one subtask and starts the next from
    rest — closing the gripper, settling above the hole, regrasping — while the regimes inside a
    subtask flow into each other. The cost of starting a stage at frame b is
    ``rest_weight`` × (the residual of one line through all frames) × a_b, where a_b ∈ [0, 1] is
    the fastest RoI's centroid speed around b (median over ``rest_window`` frames against tracking
    jumps; 1 from ``rest_full_motion`` × the demo's 90th-percentile speed up, so only slowing
    towards rest, not a slower phase, draws a boundary). The DP then prefers pauses, and the line
    residual decides *which* pauses when there are more than boundaries (regrasps inside a subtask).
    Nothing here is per task: the rule uses only the RoIs' flow and the number of subtasks.
``oracle``
    The simulator's true stage (``/sim/ground_truth/state``). Sim only; for measuring, never for
    a reward that must work on a real robot.
``vlm``
    A vision-language model over the colour frames, with shuffling and majority voting
    (:mod:`flora.learning.vlm_labels`, imported only when asked for).
a file
    Labels a person wrote. YAML, one entry per bag (by file name), either the stage of every
    step (index or subtask name) or the first step of each stage::

        box_open_default_scripted_seed0000.mcap: [0, 0, 0, 1, 1, 2]
        box_open_default_scripted_seed0001.mcap: {reach_handle: 0, open_lid: 18, opened: 33}

    or CSV with a header ``bag,step,stage`` and one row per step (stage as index or name).
    Steps are frame indices of the demo's flow, 0-based.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flora.learning.dataset import Demo
from flora.learning.task_spec import TaskSpec

__all__ = [
    "LABEL_SOURCES",
    "HeuristicConfig",
    "LabelError",
    "file_labels",
    "heuristic_labels",
    "label_accuracy",
    "make_labels",
    "oracle_labels",
    "rest_activity",
    "segment_piecewise_linear",
]

LABEL_SOURCES = ("heuristic", "oracle", "vlm")
"""The named label sources; anything else given to :func:`make_labels` is a labels file path."""


class LabelError(ValueError):
    """Labels that cannot be produced or read; the message names the bag or file."""


@dataclass(frozen=True)
class HeuristicConfig:
    """Settings of the flow-event segmentation."""

    done_stage: str = "auto"
    """Whether the spec's last subtask is the success state: ``"yes"``, ``"no"``, or ``"auto"`` (yes when
    any demo reports success — an episode that ends on success has nothing after it to label)."""
    min_segment_fraction: float = 0.04
    """Shortest stage segment, as a fraction of the frames before success (and at least 2 frames)."""
    min_motion: float = 0.005
    """Metres: a signal whose range over the demo is smaller is tracking noise and is not used."""
    rest_weight: float = 0.15
    """How strongly stage boundaries are drawn to frames where the RoIs are at rest (module docstring); 0 gives
    the pure piecewise-linear split."""
    rest_window: int = 3
    """Frames of the running median over each RoI's speed before taking the fastest (odd, >= 1)."""
    rest_full_motion: float = 0.7
    """Fraction of the demo's 90th-percentile speed at and above which a frame counts as fully moving (cost 1)."""

    def __post_init__(self) -> None:
        if self.done_stage not in ("auto", "yes", "no"):
            raise ValueError(f"done_stage must be 'auto', 'yes' or 'no', got {self.done_stage!r}")
        if not 0.0 <= self.min_segment_fraction < 0.5:
            raise ValueError(f"min_segment_fraction must be in [0, 0.5), got {self.min_segment_fraction}")
        if not self.rest_weight >= 0.0:
            raise ValueError(f"rest_weight must be >= 0, got {self.rest_weight}")
        if self.rest_window < 1 or self.rest_window % 2 == 0:
            raise ValueError(f"rest_window must be an odd number >= 1, got {self.rest_window}")
        if not 0.0 < self.rest_full_motion <= 1.0:
            raise ValueError(f"rest_full_motion must be in (0, 1], got {self.rest_full_motion}")


# ---------------------------------------------------------------------------------------------------
# oracle


def oracle_labels(demos: Sequence[Demo], spec: TaskSpec) -> list[np.ndarray]:
    """The sim's true stage per step; LabelError naming a bag without ground truth."""
    out = []
    for d in demos:
        if d.oracle_stages is None:
            raise LabelError(f"{d.bag}: no /sim/ground_truth/state topic: oracle labels exist only for sim bags")
        out.append(_check(d, np.asarray(d.oracle_stages, dtype=np.int64), spec))
    return out


# ---------------------------------------------------------------------------------------------------
# heuristic


def _centroids(demo: Demo, upto: int) -> np.ndarray:
    """(upto, R, 3) RoI centroids of the first ``upto`` frames."""
    from flora.potential.primitives import centroid

    flows = demo.flows[:upto]
    return np.array([[centroid(f, n) for n in flows[0].names] for f in flows])


def rest_activity(cents: np.ndarray, window: int = 3, full_motion: float = 0.7) -> np.ndarray:
    """(T,) motion around each frame in [0, 1]: 0 where every RoI is at rest, 1 at full speed.

    ``cents`` is (T, R, 3). Speed of a RoI between frames t and t+1 is its centroid's step; a
    running median over ``window`` steps removes single-step tracking jumps (an occluded RoI's
    points slipping at once); the fastest RoI counts; the demo's own pace is the unit: speeds at
    or above ``full_motion`` × its 90th percentile are 1, so moving phases of different speeds
    cost the same and only slowing towards rest draws a boundary. Frame b gets the mean of the
    steps into and out of it (the ends, their one step).
    """
    t_len = len(cents)
    if t_len < 2:
        return np.zeros(t_len)
    step = np.linalg.norm(np.diff(cents, axis=0), axis=2)  # (T-1, R)
    half = window // 2
    if half:
        padded = np.concatenate([np.repeat(step[:1], half, 0), step, np.repeat(step[-1:], half, 0)])
        step = np.median(np.lib.stride_tricks.sliding_window_view(padded, window, axis=0), axis=-1)
    speed = step.max(axis=1)
    unit = full_motion * float(np.percentile(speed, 90))
    speed = np.clip(speed / unit, 0.0, 1.0) if unit > 1e-12 else np.zeros_like(speed)
    out = np.empty(t_len)
    out[0], out[-1] = speed[0], speed[-1]
    out[1:-1] = 0.5 * (speed[:-1] + speed[1:])
    return out


def _signals(demo: Demo, upto: int, min_motion: float, cents: np.ndarray | None = None) -> np.ndarray:
    """(upto, S) motion signals of the first ``upto`` frames, each scaled to [0, 1] over them."""
    flows = demo.flows[:upto]
    names = flows[0].names
    cents = _centroids(demo, upto) if cents is None else cents  # (T, R, 3)
    columns = [cents[:, r, a] - cents[0, r, a] for r in range(len(names)) for a in range(3)]
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            columns.append(np.linalg.norm(cents[:, i] - cents[:, j], axis=1))
    sig = np.stack(columns, axis=1)
    span = sig.max(axis=0) - sig.min(axis=0)
    keep = span >= min_motion
    if not keep.any():
        return np.zeros((len(flows), 0))
    return (sig[:, keep] - sig[:, keep].min(axis=0)) / span[keep]


def _segment_costs(y: np.ndarray) -> np.ndarray:
    """cost[i, j] = squared residual of the best line through frames i..j-1 (summed over signals)."""
    t_len, _ = y.shape
    t = np.arange(t_len, dtype=np.float64)
    zero = np.zeros((1, *y.shape[1:]))

    def cum(a: np.ndarray) -> np.ndarray:
        return np.concatenate([zero if a.ndim == 2 else np.zeros(1), np.cumsum(a, axis=0)])

    c_t, c_t2 = cum(t), cum(t * t)
    c_y, c_y2, c_ty = cum(y), cum(y * y), cum(t[:, None] * y)
    i, j = np.meshgrid(np.arange(t_len + 1), np.arange(t_len + 1), indexing="ij")
    n = (j - i).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        s_t = (c_t[j] - c_t[i])
        s_tt = (c_t2[j] - c_t2[i]) - np.where(n > 0, s_t**2 / n, 0.0)
        s_y = c_y[j] - c_y[i]
        s_yy = (c_y2[j] - c_y2[i]) - np.where(n[..., None] > 0, s_y**2 / n[..., None], 0.0)
        s_ty = (c_ty[j] - c_ty[i]) - np.where(n[..., None] > 0, s_t[..., None] * s_y / n[..., None], 0.0)
        fit = np.where(s_tt[..., None] > 1e-12, s_ty**2 / s_tt[..., None], 0.0)
    cost = np.clip(s_yy - fit, 0.0, None).sum(axis=-1)
    cost[j <= i] = np.inf
    return cost


def segment_piecewise_linear(y: np.ndarray, segments: int, min_length: int = 2,
                             boundary_cost: np.ndarray | None = None) -> list[int]:
    """Start frames of the ``segments`` contiguous pieces of ``y`` (T, S) best fitted by lines.

    Exact dynamic programming over boundaries; each piece holds at least ``min_length`` frames
    (shortened when the sequence is too short for that). ``boundary_cost`` (T,), when given, is
    added for each piece that starts at that frame (the first piece, at 0, pays nothing): the
    fit is then traded against where boundaries may fall. Returns ``[0, b_1, …, b_{segments-1}]``.
    """
    t_len = len(y)
    if segments < 1:
        raise ValueError("segments must be >= 1")
    if segments == 1:
        return [0]
    if t_len < segments:  # fewer frames than stages: one frame each, the last stages empty
        return [min(k, t_len) for k in range(segments)]
    min_length = max(1, min(min_length, t_len // segments))
    y2 = y if y.ndim == 2 else y[:, None]
    cost = _segment_costs(y2) if y2.shape[1] else np.zeros((t_len + 1, t_len + 1))
    idx = np.arange(t_len + 1)
    cost = np.where(idx[None, :] - idx[:, None] >= min_length, cost, np.inf)
    if boundary_cost is not None:
        boundary_cost = np.asarray(boundary_cost, dtype=np.float64)
        if boundary_cost.shape != (t_len,):
            raise ValueError(f"boundary_cost must have one entry per frame ({t_len}), got shape {boundary_cost.shape}")
        cost = cost + np.append(boundary_cost, 0.0)[:, None]  # a piece i..j-1 pays for starting at i
    best = cost[0].copy()  # best[j]: the cheapest single piece covering frames 0..j-1 (its start cost unused)
    if boundary_cost is not None:
        best -= boundary_cost[0]
    back: list[np.ndarray] = []
    for _ in range(1, segments):
        total = best[:, None] + cost  # (i, j): the best pieces up to i, then one piece i..j-1
        arg = np.argmin(total, axis=0)
        best = total[arg, idx]
        back.append(arg)
    starts = []
    j = t_len
    for arg in reversed(back):
        j = int(arg[j])
        starts.append(j)
    return [0, *reversed(starts)]


def _labels_from_starts(starts: Sequence[int], length: int) -> np.ndarray:
    labels = np.zeros(length, dtype=np.int64)
    for k, s in enumerate(starts):
        labels[s:] = k
    return labels


def heuristic_labels(demos: Sequence[Demo], spec: TaskSpec, config: HeuristicConfig | None = None) -> list[np.ndarray]:
    """Flow-event stage labels for each demo (module docstring); never looks at sim ground truth."""
    cfg = config or HeuristicConfig()
    k = spec.num_stages
    done = cfg.done_stage == "yes" or (cfg.done_stage == "auto" and any(d.succeeded for d in demos))
    out = []
    for d in demos:
        first = d.first_success
        if done and k > 1:
            upto = first if first is not None and first > 0 else d.length
            work = k - 1
        else:
            upto, work = d.length, k
        if upto >= work:
            cents = _centroids(d, upto)
            y = _signals(d, upto, cfg.min_motion, cents)
            min_len = max(2, math.ceil(cfg.min_segment_fraction * upto))
            rest = None
            if cfg.rest_weight > 0.0 and work > 1 and y.shape[1]:
                one_line = float(_segment_costs(y)[0, upto])  # the residual scale of this demo's signals
                rest = cfg.rest_weight * one_line * rest_activity(cents, cfg.rest_window, cfg.rest_full_motion)
            starts = segment_piecewise_linear(y, work, min_len, rest)
        else:
            starts = list(range(work))
        labels = _labels_from_starts([min(s, upto) for s in starts], d.length)
        if done and k > 1 and first is not None:
            labels[first:] = k - 1
        out.append(_check(d, labels, spec))
    return out


# ---------------------------------------------------------------------------------------------------
# files


def _stage_index(value: Any, spec: TaskSpec, where: str) -> int:
    names = [s.name for s in spec.subtasks]
    if isinstance(value, str):
        if value in names:
            return names.index(value)
        if value.strip().lstrip("-").isdigit():
            value = int(value)
        else:
            raise LabelError(f"{where}: unknown stage {value!r} (subtasks: {', '.join(names)})")
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise LabelError(f"{where}: a stage is a subtask name or an index, got {value!r}")
    if not 0 <= int(value) < len(names):
        raise LabelError(f"{where}: stage index {value} is outside 0..{len(names) - 1}")
    return int(value)


def _read_label_file(path: Path, spec: TaskSpec) -> dict[str, dict[int, int] | list[int]]:
    """bag name → per-step list, or → {stage: first step} (YAML) / {step: stage} (CSV)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise LabelError(f"{path}: cannot read labels: {exc}") from exc
    out: dict[str, Any] = {}
    if path.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
        if not rows or not {"bag", "step", "stage"} <= set(rows[0]):
            raise LabelError(f"{path}: a labels CSV needs the header bag,step,stage")
        for n, row in enumerate(rows, start=2):
            where = f"{path}:{n}"
            try:
                step = int(row["step"])
            except (TypeError, ValueError):
                raise LabelError(f"{where}: step {row['step']!r} is not an integer") from None
            steps = out.setdefault(Path(row["bag"]).name, {"__steps__": {}})["__steps__"]
            if step in steps:
                raise LabelError(f"{where}: step {step} of {row['bag']} given twice")
            steps[step] = _stage_index(row["stage"], spec, where)
        return out
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise LabelError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, Mapping):
        raise LabelError(f"{path}: labels YAML maps bag file names to a list of stages or to {{stage: first step}}")
    for bag, value in data.items():
        where = f"{path}: {bag}"
        if isinstance(value, list):
            out[Path(str(bag)).name] = [_stage_index(v, spec, f"{where}[{i}]") for i, v in enumerate(value)]
        elif isinstance(value, Mapping):
            firsts = {}
            for stage, step in value.items():
                if isinstance(step, bool) or not isinstance(step, int) or step < 0:
                    raise LabelError(f"{where}: first step of {stage!r} must be an integer >= 0, got {step!r}")
                firsts[_stage_index(stage, spec, where)] = step
            out[Path(str(bag)).name] = {"__firsts__": firsts}
        else:
            raise LabelError(f"{where}: expected a list of stages or a mapping stage -> first step")
    return out


def file_labels(path: str | Path, demos: Sequence[Demo], spec: TaskSpec) -> list[np.ndarray]:
    """Labels from a file a person wrote (module docstring); LabelError naming the file and bag."""
    path = Path(path)
    table = _read_label_file(path, spec)
    out = []
    for d in demos:
        entry = table.get(d.name)
        if entry is None:
            raise LabelError(f"{path}: no labels for bag {d.name} (labels are keyed by bag file name)")
        where = f"{path}: {d.name}"
        if isinstance(entry, list):
            if len(entry) != d.length:
                raise LabelError(f"{where}: {len(entry)} labels for {d.length} steps")
            labels = np.array(entry, dtype=np.int64)
        elif "__steps__" in entry:
            steps = entry["__steps__"]
            missing = sorted(set(range(d.length)) - set(steps))
            if missing:
                raise LabelError(f"{where}: no label for step(s) {missing[:10]}{' …' if len(missing) > 10 else ''}")
            extra = sorted(set(steps) - set(range(d.length)))
            if extra:
                raise LabelError(f"{where}: step(s) {extra[:10]} beyond the demo's {d.length} steps")
            labels = np.array([steps[t] for t in range(d.length)], dtype=np.int64)
        else:
            firsts = entry["__firsts__"]
            order = sorted(firsts.items())
            if any(b[1] < a[1] for a, b in itertools.pairwise(order)):
                raise LabelError(f"{where}: first steps must not decrease with the stage index: {order}")
            labels = np.zeros(d.length, dtype=np.int64)
            for stage, step in order:
                labels[min(step, d.length):] = stage
        out.append(_check(d, labels, spec))
    return out


# ---------------------------------------------------------------------------------------------------
# dispatch and accuracy


def _check(demo: Demo, labels: np.ndarray, spec: TaskSpec) -> np.ndarray:
    if labels.shape != (demo.length,):
        raise LabelError(f"{demo.bag}: {labels.size} labels for {demo.length} steps")
    if labels.size and (labels.min() < 0 or labels.max() >= spec.num_stages):
        raise LabelError(f"{demo.bag}: stage labels must be in 0..{spec.num_stages - 1}, found {labels.min()}"
                         f"..{labels.max()}")
    return labels


def make_labels(source: str, demos: Sequence[Demo], spec: TaskSpec, seed: int = 0,
                heuristic: HeuristicConfig | None = None) -> list[np.ndarray]:
    """Labels from ``source``: ``heuristic``, ``oracle``, ``vlm`` or a labels file path."""
    if source == "heuristic":
        return heuristic_labels(demos, spec, heuristic)
    if source == "oracle":
        return oracle_labels(demos, spec)
    if source == "vlm":
        try:
            from flora.learning.vlm_labels import vlm_labels
        except ImportError as exc:
            raise LabelError(
                f"--labels vlm needs flora.learning.vlm_labels, which is not available here ({exc}); "
                "use --labels heuristic, oracle (sim bags) or a labels file"
            ) from exc
        return [_check(d, np.asarray(lab, dtype=np.int64), spec)
                for d, lab in zip(demos, vlm_labels(demos, spec, seed=seed), strict=True)]
    path = Path(source)
    if not path.is_file():
        raise LabelError(f"labels {source!r}: not one of {', '.join(LABEL_SOURCES)} and no such file")
    return file_labels(path, demos, spec)


def label_accuracy(labels: Sequence[np.ndarray], demos: Sequence[Demo]) -> dict[str, float] | None:
    """Fraction of steps whose label equals the sim's true stage: per bag and ``"overall"`` (all
    steps pooled); None when any demo lacks ground truth."""
    if any(d.oracle_stages is None for d in demos):
        return None
    out: dict[str, float] = {}
    hits = total = 0
    for d, lab in zip(demos, labels, strict=True):
        ok = int(np.count_nonzero(np.asarray(lab) == d.oracle_stages))
        out[d.name] = ok / d.length
        hits, total = hits + ok, total + d.length
    out["overall"] = hits / max(total, 1)
    return out
