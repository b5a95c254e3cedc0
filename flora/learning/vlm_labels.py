"""Stage labels μ_t from a vision-language model, with shuffling and majority voting (paper V-B).

The paper lets a VLM annotate every demonstration frame with the index of its subtask, and reduces
annotation noise with *shuffling* (Ma et al. 2024, "Vision language models are in-context value
learners": frames are shown out of temporal order, so the model has to judge each frame by what it
shows instead of copying a trend over the sequence) and *majority voting*. Here, per demo:

1. **Sample** ``samples_per_demo`` frames evenly in time (the first and last always among them):
   labelling every frame would cost one image per step and adds nothing, stages last many frames.
2. **Vote** ``votes`` times. Each vote shuffles the sampled frames with its own permutation and
   sends them in queries of at most ``frames_per_query`` images over the OpenAI-compatible chat API
   (:class:`~flora.learning.llm_client.ChatClient`; images as base64 PNG/JPEG ``image_url`` content
   parts, encoded with OpenCV). Each query shows the episode's first frame as an unshuffled
   reference, then "Frame 1..m" in shuffled order, and asks for ``{"stages": [...]}`` — one subtask
   index per frame, in the order shown. Answers are mapped back to the frames' time indices.
   A reply that cannot be read (not JSON, wrong length, an index out of range, an unknown subtask
   name) is counted and the query asked again, up to ``max_attempts``; then it is skipped, and those
   frames get one vote fewer.
3. **Aggregate.** Each sampled frame's label is the majority of its votes. With ``monotone`` (the
   default), the labels are then made non-decreasing in time — the demonstrations are successful
   executions of an *ordered* subtask list, so a stage never comes back once left — by choosing, by
   dynamic programming, the non-decreasing sequence that disagrees with the fewest votes overall.
   Where the per-frame majority is already non-decreasing this *is* the majority; elsewhere it is
   the smallest change to it, weighted by how confident each frame's vote was (a 2–1 frame yields
   before a 3–0 frame). Ties between stages keep the lower one; a frame with no vote at all takes
   its neighbours' value.
4. **Interpolate** to every step: each step takes the label of the nearest sampled frame (a stage
   boundary lies halfway between the two sampled frames that disagree).

Configuration of the endpoint: ``FLORA_VLM_BASE_URL`` / ``FLORA_VLM_MODEL`` / ``FLORA_VLM_API_KEY``,
falling back to the ``FLORA_LLM_*`` and ``OPENAI_*`` names (:meth:`ChatClient.from_env`), or pass a
client. Inputs are lists of RGB frames, or :class:`~flora.learning.dataset.Demo` objects whose bags
hold the colour topic (the frames are read from the bag, one demo at a time).
"""

from __future__ import annotations

import base64
import json
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from flora.learning.labels import LabelError
from flora.learning.llm_client import ChatClient, LLMError
from flora.learning.task_spec import TaskSpec

if TYPE_CHECKING:
    from flora.learning.dataset import Demo

__all__ = [
    "VLMLabelConfig",
    "VLMLabelError",
    "VLMLabelResult",
    "VLMLabelStats",
    "aggregate_votes",
    "demo_frames",
    "encode_image",
    "label_demos",
    "parse_stage_reply",
    "vlm_labels",
]

log = logging.getLogger(__name__)

_REASON_CHARS = 200


class VLMLabelError(LabelError):
    """Labels that cannot be produced: no endpoint, unreadable frames, or no usable answer for a demo.

    A :class:`~flora.learning.labels.LabelError` (so a ValueError), as every label source raises.
    """


@dataclass(frozen=True)
class VLMLabelConfig:
    """How the VLM is asked; every field bounds cost or sets the noise reduction."""

    votes: int = 3
    """Independent shuffled passes over each demo's sampled frames (majority voting needs >= 3)."""
    samples_per_demo: int = 16
    """Frames of each demo that are labelled (evenly in time, first and last included)."""
    frames_per_query: int = 8
    """Images per request besides the reference frame (a model's image limit and context bound it)."""
    max_attempts: int = 2
    """Requests per query when replies cannot be read (transport retries are the client's own)."""
    temperature: float = 0.2
    """Low: the answer should depend on the frames, the shuffling provides the diversity between votes."""
    max_tokens: int | None = 300
    """Reply cap: the answer is one short JSON object (and some models think aloud before it)."""
    image_format: str = "png"
    """``"png"`` (lossless) or ``"jpeg"`` (smaller requests)."""
    max_side: int = 448
    """Frames larger than this (pixels, longest side) are downscaled before encoding."""
    reference_frame: bool = True
    """Show the episode's first frame, unshuffled, as a reference in every query."""
    monotone: bool = True
    """Make each demo's labels non-decreasing in time (module docstring, step 3)."""

    def __post_init__(self) -> None:
        if self.votes < 1 or self.samples_per_demo < 2 or self.frames_per_query < 1 or self.max_attempts < 1:
            raise ValueError("votes, frames_per_query, max_attempts must be >= 1 and samples_per_demo >= 2")
        if self.image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format must be 'png' or 'jpeg', got {self.image_format!r}")
        if self.max_side < 16:
            raise ValueError(f"max_side must be >= 16 pixels, got {self.max_side}")


@dataclass
class VLMLabelStats:
    """What labelling cost and how reliable the answers were."""

    queries: int = 0
    """Queries made (frames-to-label batches); each is one or more requests."""
    requests: int = 0
    """Chat requests sent (re-asks after unreadable replies included; transport retries not)."""
    invalid_replies: int = 0
    """Replies that could not be read as one stage per frame."""
    failed_requests: int = 0
    """Requests that failed at the endpoint (after the client's retries)."""
    skipped_queries: int = 0
    """Queries that gave no usable answer after ``max_attempts``."""
    reasons: list[str] = field(default_factory=list)
    """Why replies were rejected or requests failed, one line each."""
    unvoted_frames: int = 0
    """Sampled frames that got no vote at all (labelled from their neighbours)."""
    agreement: float = math.nan
    """Mean over sampled frames of the fraction of votes equal to the final label (1 = unanimous)."""


@dataclass(frozen=True)
class VLMLabelResult:
    labels: list[np.ndarray]
    """Per demo, (T,) int64 stage index of every step."""
    sampled: list[np.ndarray]
    """Per demo, the step indices that were shown to the VLM."""
    votes: list[np.ndarray]
    """Per demo, (len(sampled), num_stages) vote counts of each sampled frame."""
    stats: VLMLabelStats


# ----------------------------------------------------------------------------------------------
# Frames and images


def encode_image(rgb: np.ndarray, image_format: str = "png", max_side: int = 448) -> str:
    """An RGB (or grey) uint8 frame as a ``data:`` URL for an ``image_url`` content part (OpenCV encoding)."""
    import cv2

    image = np.asarray(rgb)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4) or image.shape[0] < 1 or image.shape[1] < 1:
        raise VLMLabelError(f"a frame must be (H, W, 3) RGB, got shape {image.shape}")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and np.nanmax(image) <= 1.0:
            image = image * 255.0  # float frames in [0, 1]
        image = np.clip(np.nan_to_num(image), 0, 255).astype(np.uint8)
    image = image[..., :3]
    h, w = image.shape[:2]
    if max(h, w) > max_side:
        scale = max_side / max(h, w)
        image = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
    bgr = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)  # OpenCV encodes BGR
    ok, buffer = cv2.imencode(".png" if image_format == "png" else ".jpg", bgr)
    if not ok:
        raise VLMLabelError("OpenCV could not encode a frame")
    mime = "image/png" if image_format == "png" else "image/jpeg"
    return f"data:{mime};base64,{base64.b64encode(buffer.tobytes()).decode('ascii')}"


def demo_frames(demo: Demo, topic: str | None = None) -> list[np.ndarray]:
    """The colour frame of every step of ``demo``, read from its bag (the last frame at or before each stamp)."""
    from flora.bags import BagError, BagReader
    from flora.robot.topics import CameraTopics
    from flora_msgs_py import sensors

    topic = topic or CameraTopics().color
    stamps: list[int] = []
    images: list[np.ndarray] = []
    try:
        for m in BagReader(demo.bag).messages({topic}):
            stamps.append(m.stamp_ns)
            images.append(sensors.image_from_msg(m.msg))
    except (BagError, ValueError) as exc:
        raise VLMLabelError(f"{demo.bag}: cannot read colour frames: {exc}") from exc
    if not images:
        raise VLMLabelError(f"{demo.bag}: no {topic} frames; VLM labels need the colour images in the bag")
    order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
    sorted_stamps = np.asarray(stamps, dtype=np.int64)[order]
    idx = np.clip(np.searchsorted(sorted_stamps, np.asarray(demo.stamps_ns), side="right") - 1, 0, None)
    return [images[order[i]] for i in idx]


def _sample_indices(length: int, samples: int) -> np.ndarray:
    return np.unique(np.round(np.linspace(0, length - 1, min(samples, length))).astype(np.int64))


# ----------------------------------------------------------------------------------------------
# The query and its reply


def _system_text() -> str:
    return ("You annotate frames of robot manipulation videos with the subtask the robot is performing. "
            "Judge each frame only by what it shows. Answer with JSON only.")


def _query_text(spec: TaskSpec, count: int, reference: bool) -> str:
    subtasks = "\n".join(f"  {i}: {s.name} — {s.description}" if s.description else f"  {i}: {s.name}"
                         for i, s in enumerate(spec.subtasks))
    ref = ("The first image is the episode's first frame, for reference only (do not label it). "
           if reference else "")
    example = ", ".join(str(i % spec.num_stages) for i in range(min(count, 3)))
    return (
        f"Task: {spec.description}\n"
        f"The task's subtasks, in the order they are done (index: name — description):\n{subtasks}\n\n"
        f"{ref}Then come {count} frames of the same episode, labelled Frame 1 to Frame {count}. They are "
        "shuffled: their order says nothing about time. For each frame, give the index of the subtask being "
        "performed in it (a subtask that is complete counts as the next one; the last subtask also covers "
        "the finished task).\n"
        f'Reply with one JSON object {{"stages": [...]}} holding {count} integers, one per frame in the '
        f'order shown, e.g. {{"stages": [{example}{", ..." if count > 3 else ""}]}}.'
    )


def _messages(spec: TaskSpec, images: Sequence[str], reference: str | None) -> list[dict[str, Any]]:
    content: list[dict[str, Any]] = [{"type": "text", "text": _query_text(spec, len(images), reference is not None)}]
    if reference is not None:
        content += [{"type": "text", "text": "Reference (first frame of the episode):"},
                    {"type": "image_url", "image_url": {"url": reference}}]
    for i, url in enumerate(images):
        content += [{"type": "text", "text": f"Frame {i + 1}:"}, {"type": "image_url", "image_url": {"url": url}}]
    return [{"role": "system", "content": _system_text()}, {"role": "user", "content": content}]


def _json_candidates(text: str) -> list[str]:
    """Pieces of ``text`` that may be the answer: fenced blocks, then the outermost {...} and [...]."""
    out = re.findall(r"```(?:json)?\s*\n?(.*?)```", text, flags=re.S)
    for opener, closer in (("{", "}"), ("[", "]")):
        start, end = text.find(opener), text.rfind(closer)
        if 0 <= start < end:
            out.append(text[start : end + 1])
    return out


def _stage_value(value: object, spec: TaskSpec) -> int:
    names = [s.name.lower() for s in spec.subtasks]
    if isinstance(value, bool):
        raise ValueError(f"stage {value!r} is not an index")
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, str):
        v = value.strip().lower()
        if v in names:
            return names.index(v)
        if not re.fullmatch(r"\d+", v):
            raise ValueError(f"unknown subtask {value!r}")
        value = int(v)
    if not isinstance(value, int):
        raise ValueError(f"stage {value!r} is not an index")
    if not 0 <= value < spec.num_stages:
        raise ValueError(f"stage {value} is outside 0..{spec.num_stages - 1}")
    return value


def parse_stage_reply(text: str, count: int, spec: TaskSpec) -> list[int]:
    """The ``count`` stage indices in a reply, in the order the frames were shown; ValueError if unreadable.

    Accepts ``{"stages": [...]}`` (the asked-for form), a bare list, or a mapping keyed by frame
    number (``{"1": 0, "Frame 2": 1}``); stages as indices, digit strings or subtask names.
    """
    last_error = "no JSON in the reply"
    for piece in _json_candidates(text or ""):
        try:
            data = json.loads(piece)
        except ValueError:
            last_error = "the reply's JSON does not parse"
            continue
        if isinstance(data, dict):
            inner = next((data[k] for k in ("stages", "labels", "subtasks", "answer", "frames") if k in data), None)
            data = inner if inner is not None else data
        if isinstance(data, dict):  # keyed by frame number
            keyed: dict[int, object] = {}
            for key, value in data.items():
                m = re.search(r"\d+", str(key))
                if m:
                    keyed[int(m.group())] = value
            if sorted(keyed) != list(range(1, count + 1)):
                last_error = f"expected frames 1..{count}, got keys {sorted(keyed)[:12]}"
                continue
            data = [keyed[i] for i in range(1, count + 1)]
        if not isinstance(data, list):
            last_error = f"expected a list of {count} stages, got {type(data).__name__}"
            continue
        if len(data) != count:
            last_error = f"expected {count} stages, got {len(data)}"
            continue
        try:
            return [_stage_value(v, spec) for v in data]
        except ValueError as exc:
            last_error = str(exc)
    raise ValueError(last_error)


# ----------------------------------------------------------------------------------------------
# Aggregation


def aggregate_votes(votes: np.ndarray, monotone: bool = True) -> np.ndarray:
    """Labels of the sampled frames from their (S, K) vote counts (module docstring, step 3)."""
    votes = np.asarray(votes, dtype=np.float64)
    s_len, k = votes.shape
    totals = votes.sum(axis=1)
    if not monotone:
        labels = np.argmax(votes, axis=1)  # ties: the lower stage
        voted = np.flatnonzero(totals > 0)
        if voted.size and voted.size < s_len:  # unvoted frames: the nearest voted one
            nearest = voted[np.argmin(np.abs(np.arange(s_len)[:, None] - voted[None, :]), axis=1)]
            labels = labels[nearest]
        return labels.astype(np.int64)
    # cost[i, s]: votes frame i has against label s. best[s]: cheapest non-decreasing prefix ending in s.
    cost = totals[:, None] - votes
    best = cost[0].copy()
    back = np.zeros((s_len, k), dtype=np.int64)
    for i in range(1, s_len):
        # The cheapest prefix ending in a label <= s (ties: the lower label, np.argmin takes the first).
        run_arg = np.zeros(k, dtype=np.int64)
        for s in range(1, k):
            run_arg[s] = run_arg[s - 1] if best[run_arg[s - 1]] <= best[s] else s
        back[i] = run_arg
        best = best[run_arg] + cost[i]
    labels = np.zeros(s_len, dtype=np.int64)
    labels[-1] = int(np.argmin(best))
    for i in range(s_len - 1, 0, -1):
        labels[i - 1] = back[i, labels[i]]
    return labels


def _to_every_step(sampled: np.ndarray, labels: np.ndarray, length: int) -> np.ndarray:
    """Each step takes the label of the nearest sampled step (the earlier one on a tie)."""
    steps = np.arange(length)
    right = np.clip(np.searchsorted(sampled, steps, side="left"), 0, len(sampled) - 1)
    left = np.clip(right - 1, 0, len(sampled) - 1)
    use_left = np.abs(steps - sampled[left]) <= np.abs(sampled[right] - steps)
    return np.where(use_left, labels[left], labels[right]).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# Labelling


def _ask(client: ChatClient, spec: TaskSpec, images: Sequence[str], reference: str | None,
         config: VLMLabelConfig, stats: VLMLabelStats, rng: np.random.Generator) -> list[int] | None:
    stats.queries += 1
    messages = _messages(spec, images, reference)
    for _ in range(config.max_attempts):
        stats.requests += 1
        try:
            response = client.chat(messages, temperature=config.temperature, max_tokens=config.max_tokens,
                                   extra={"seed": int(rng.integers(0, 2**31 - 1))})
        except LLMError as exc:
            stats.failed_requests += 1
            stats.reasons.append(_short(f"request failed: {exc}"))
            if not exc.retryable:  # a bad key or a model without image input will not get better
                raise VLMLabelError(f"the VLM endpoint refused the request: {exc}") from exc
            continue
        try:
            return parse_stage_reply(response.contents[0] if response.contents else "", len(images), spec)
        except ValueError as exc:
            stats.invalid_replies += 1
            stats.reasons.append(_short(f"unreadable reply: {exc}"))
    stats.skipped_queries += 1
    return None


def _short(text: str) -> str:
    s = " ".join(text.split())
    return s if len(s) <= _REASON_CHARS else s[: _REASON_CHARS - 1] + "…"


def label_demos(
    demos: Sequence[Sequence[np.ndarray] | Demo],
    spec: TaskSpec,
    client: ChatClient | None = None,
    *,
    config: VLMLabelConfig | None = None,
    votes: int | None = None,
    frames_per_query: int | None = None,
    seed: int = 0,
) -> VLMLabelResult:
    """Stage labels of every step of every demo, with the votes and statistics behind them.

    ``demos``: per demo, its RGB frames (one per step) or a :class:`~flora.learning.dataset.Demo`
    whose bag holds them. ``client`` defaults to :meth:`ChatClient.from_env` with prefix
    ``FLORA_VLM``. ``votes`` / ``frames_per_query`` override the config's fields. Raises
    :class:`VLMLabelError` when there is no endpoint, the endpoint refuses the requests, or a demo
    got no usable answer at all.
    """
    cfg = config or VLMLabelConfig()
    overrides = {k: v for k, v in (("votes", votes), ("frames_per_query", frames_per_query)) if v is not None}
    cfg = replace(cfg, **overrides) if overrides else cfg
    if client is None:
        try:
            client = ChatClient.from_env(prefix="FLORA_VLM")
        except LLMError as exc:
            raise VLMLabelError(f"VLM labels need an OpenAI-compatible endpoint with image input: {exc}") from exc
    rng = np.random.default_rng(seed)
    stats = VLMLabelStats()
    all_labels, all_sampled, all_votes = [], [], []
    agreements: list[float] = []
    for d, demo in enumerate(demos):
        is_demo = hasattr(demo, "bag") and hasattr(demo, "stamps_ns")  # a Demo, not a list/array of frames
        frames = demo_frames(demo) if is_demo else demo
        name = str(demo.bag) if is_demo else f"demo {d}"
        length = len(frames)
        if length == 0:
            raise VLMLabelError(f"{name}: no frames")
        sampled = _sample_indices(length, cfg.samples_per_demo)
        encoded = [encode_image(frames[int(i)], cfg.image_format, cfg.max_side) for i in sampled]
        reference = encode_image(frames[0], cfg.image_format, cfg.max_side) if cfg.reference_frame else None
        counts = np.zeros((len(sampled), spec.num_stages), dtype=np.int64)
        for _ in range(cfg.votes):
            order = rng.permutation(len(sampled))  # the GVL shuffle: a new order for every vote
            for start in range(0, len(order), cfg.frames_per_query):
                chunk = order[start : start + cfg.frames_per_query]
                answer = _ask(client, spec, [encoded[i] for i in chunk], reference, cfg, stats, rng)
                if answer is not None:
                    counts[chunk, answer] += 1  # frame chunk[j] was shown as Frame j+1
        if counts.sum() == 0:
            raise VLMLabelError(f"{name}: the VLM gave no usable answer ({stats.reasons[-1] if stats.reasons else ''})")
        labels = aggregate_votes(counts, cfg.monotone)
        totals = counts.sum(axis=1)
        stats.unvoted_frames += int(np.count_nonzero(totals == 0))
        voted = totals > 0
        agreements += (counts[voted, labels[voted]] / totals[voted]).tolist()
        all_labels.append(_to_every_step(sampled, labels, length))
        all_sampled.append(sampled)
        all_votes.append(counts)
        log.info("VLM labels for %s: %d frames sampled, stages %s", name, len(sampled), labels.tolist())
    stats.agreement = float(np.mean(agreements)) if agreements else math.nan
    return VLMLabelResult(all_labels, all_sampled, all_votes, stats)


def vlm_labels(
    demos: Sequence[Sequence[np.ndarray] | Demo],
    spec: TaskSpec,
    client: ChatClient | None = None,
    *,
    config: VLMLabelConfig | None = None,
    votes: int | None = None,
    frames_per_query: int | None = None,
    seed: int = 0,
) -> list[np.ndarray]:
    """Per demo, the (T,) int64 stage label of every step (:func:`label_demos` without the detail)."""
    return label_demos(demos, spec, client, config=config, votes=votes, frames_per_query=frames_per_query,
                       seed=seed).labels
