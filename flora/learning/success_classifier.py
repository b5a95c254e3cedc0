"""A success classifier learned from demonstration frames: p(task done | one colour frame).

On hardware nothing says when the task is done (:mod:`flora.robot.success`). SERL-style robot RL
trains a binary image classifier for that, and the paper's real-robot "Sparse" baseline is such a
classifier-based R ∈ {0, 1}. This is ours, trained on the same demonstration bags as the reward:

* labels come from each bag's ``SuccessSignal`` (the sim's flag, or what the ``success`` node
  recorded with an operator): frames where it is true are **positives**; frames more than
  ``margin_steps`` before the first success are **negatives**; the ``margin_steps`` frames right
  before it look like success and are left out rather than taught as failures;
* :func:`flora.learning.frame_cnn.frame_cnn` on frames resized to ``size``², random shifts (± ``shift``
  px) and brightness/contrast jitter, batches drawn half positive, half negative (a demo that ends
  on success has one positive frame in a hundred);
* the score is the sigmoid of the logit; success is a score ≥ ``threshold``.

A handful of demos gives a handful of positive frames, so expect false positives on states that
look like success and false negatives on successes that look new (a shifted camera, another
object): that is what such a classifier costs, and why FLORA shapes the reward instead of relying
on it alone. ``report`` says how the classifier does on its own demos (the frame at which it would
first declare success against the recorded one).

Saved as a torch file of tensors and plain values (``torch.load(weights_only=True)`` reads it).
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from flora.learning.frame_cnn import TorchThreads, frame_cnn, frames_to_tensor, random_shift
from flora.robot.success import SuccessConfig, SuccessJudge

__all__ = ["SuccessClassifier", "SuccessClassifierConfig", "SuccessFrames", "classifier_judge", "first_declared",
           "frames_from_bags", "train_success_classifier", "verdicts"]

FORMAT = "flora-success-classifier/1"


@dataclass(frozen=True)
class SuccessClassifierConfig:
    size: int = 64
    """Input side in pixels."""
    width: int = 16
    """Channels of the first conv layer."""
    margin_steps: int = 5
    """Frames right before a demo's first success that are neither positive nor negative."""
    iterations: int = 800
    batch: int = 64
    lr: float = 1e-3
    shift: int = 4
    """Random translation in pixels during training."""
    jitter: float = 0.1
    """Brightness and contrast jitter during training (± this fraction)."""
    threshold: float = 0.5
    """A score at or above this is success."""
    threads: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.size < 16 or self.width < 4 or self.width % 4:
            raise ValueError(f"size must be >= 16 and width a positive multiple of 4, got {self.size}, {self.width}")
        if self.margin_steps < 0 or self.iterations < 0 or self.batch < 2 or self.lr <= 0 or self.threads < 1:
            raise ValueError(f"bad SuccessClassifierConfig: {self}")
        if not 0.0 < self.threshold < 1.0 or not 0.0 <= self.jitter < 1.0 or self.shift < 0:
            raise ValueError(f"threshold must be in (0, 1), jitter in [0, 1), shift >= 0: {self}")


@dataclass(frozen=True)
class SuccessFrames:
    """Labelled frames of some demos: 1 success, 0 not yet, -1 left out (just before the first success)."""

    frames: list[np.ndarray]
    """Per demo, (T, H, W, 3) uint8 RGB."""
    labels: list[np.ndarray]
    """Per demo, (T,) int8 in {1, 0, -1}."""
    bags: list[str] = field(default_factory=list)

    def counts(self) -> tuple[int, int]:
        """(positives, negatives) over all demos."""
        flat = np.concatenate(self.labels) if self.labels else np.zeros(0)
        return int(np.sum(flat == 1)), int(np.sum(flat == 0))


def label_frames(successes: np.ndarray, margin_steps: int) -> np.ndarray:
    """Per-frame labels of one demo from its success flags (see :class:`SuccessFrames`)."""
    successes = np.asarray(successes, bool)
    labels = np.zeros(len(successes), np.int8)
    hits = np.flatnonzero(successes)
    if len(hits):
        first = int(hits[0])
        labels[max(0, first - margin_steps):first] = -1
        labels[successes] = 1
    return labels


def frames_from_bags(bags: Sequence[str | Path], margin_steps: int = 5) -> SuccessFrames:
    """Colour frames and their labels from demonstration bags (success sampled and held by stamp)."""
    from flora.bags import BagError, BagReader
    from flora.learning.dataset import sample_and_hold
    from flora.robot.topics import CameraTopics, FloraTopics
    from flora_msgs_py import sensors

    camera, topics = CameraTopics(), FloraTopics()
    out = SuccessFrames([], [], [])
    for bag in bags:
        color: dict[int, np.ndarray] = {}
        success: dict[int, bool] = {}
        try:
            for m in BagReader(bag).messages([camera.color, topics.success]):
                if m.topic == camera.color:
                    color[m.stamp_ns] = sensors.image_from_msg(m.msg)
                else:
                    success[m.stamp_ns] = bool(m.msg.success)
        except (BagError, ValueError) as exc:
            raise ValueError(f"{bag}: cannot read its frames and success signal: {exc}") from exc
        if not color:
            raise ValueError(f"{bag}: no colour frames on {camera.color}")
        if not success:
            raise ValueError(f"{bag}: no success signal on {topics.success} to label its frames with")
        stamps = sorted(color)
        held = sample_and_hold(np.array(stamps, np.int64), list(success), list(success.values()), False)
        out.frames.append(np.stack([color[s] for s in stamps]))
        out.labels.append(label_frames(np.array(held), margin_steps))
        out.bags.append(str(bag))
    return out


def verdicts(scores: np.ndarray, threshold: float, frames: int = 1) -> np.ndarray:
    """(T,) bool: success on each frame of one episode as the ``success`` node judges it (its
    :class:`flora.robot.success.SuccessJudge`, one score per frame) — the score at or above ``threshold``
    on this frame and the ``frames - 1`` before it (``classifier_frames``)."""
    judge = classifier_judge(threshold, frames)
    judge.start(0)
    out = np.zeros(len(scores), bool)
    for t, score in enumerate(np.asarray(scores, np.float64)):
        judge.classifier(float(score), now=0.0)
        out[t] = judge.frame(0, t, t, 0.0, now=0.0)
    return out


def classifier_judge(threshold: float, frames: int = 1) -> SuccessJudge:
    """The ``success`` node's judge for a classifier source; fed without wall time (``now=0``), nothing goes stale."""
    return SuccessJudge(SuccessConfig(source="classifier", classifier_threshold=threshold, classifier_frames=frames))


def first_declared(scores: np.ndarray, threshold: float, frames: int = 1) -> int | None:
    """The first frame the ``success`` node would declare success on (see :func:`verdicts`), or None."""
    hits = np.flatnonzero(verdicts(scores, threshold, frames))
    return int(hits[0]) if len(hits) else None


class SuccessClassifier:
    """The trained network, its config and its report; ``scores`` of frames, ``success`` of one frame."""

    def __init__(self, config: SuccessClassifierConfig | None = None, report: dict[str, Any] | None = None) -> None:
        self.config = config or SuccessClassifierConfig()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.config.seed)
            self.net = frame_cnn(self.config.width)
        self.net.eval()
        self.report: dict[str, Any] = dict(report or {})

    def scores(self, frames: np.ndarray) -> np.ndarray:
        """(T,) success probability of each (T, H, W, 3) uint8 RGB frame."""
        with TorchThreads(self.config.threads), torch.no_grad():
            logits = self.net(frames_to_tensor(frames, self.config.size))[:, 0]
        return torch.sigmoid(logits).numpy().astype(np.float64)

    def score(self, rgb: np.ndarray) -> float:
        return float(self.scores(np.asarray(rgb)[None])[0])

    def success(self, rgb: np.ndarray) -> bool:
        return self.score(rgb) >= self.config.threshold

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"format": FORMAT, "config": asdict(self.config), "report": self.report,
                    "state_dict": self.net.state_dict()}, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SuccessClassifier:
        path = Path(path)
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
            raise ValueError(f"{path}: not a readable success classifier ({exc})") from exc
        found = saved.get("format") if isinstance(saved, dict) else None
        if found != FORMAT:
            raise ValueError(f"{path}: not a success classifier (format {found!r}, expected {FORMAT!r}); "
                             "make one with `flora success train`")
        model = cls(SuccessClassifierConfig(**saved["config"]), saved.get("report"))
        try:
            model.net.load_state_dict(saved["state_dict"])
        except RuntimeError as exc:
            raise ValueError(f"{path}: its weights do not fit its config ({exc})") from exc
        model.net.eval()
        return model


def _jitter(batch: torch.Tensor, amount: float) -> torch.Tensor:
    if not amount:
        return batch
    n = batch.shape[0]
    gain = 1.0 + (torch.rand(n, 1, 1, 1) * 2 - 1) * amount
    offset = (torch.rand(n, 1, 1, 1) * 2 - 1) * amount
    mean = batch.mean(dim=(1, 2, 3), keepdim=True)
    return ((batch - mean) * gain + mean + offset).clamp(0.0, 1.0)


def train_success_classifier(data: SuccessFrames, config: SuccessClassifierConfig | None = None,
                             progress: bool = False) -> SuccessClassifier:
    """Train on labelled demo frames; the returned classifier's ``report`` says how it does on them."""
    cfg = config or SuccessClassifierConfig()
    positives, negatives = data.counts()
    if positives == 0 or negatives == 0:
        raise ValueError(f"a success classifier needs success frames and earlier frames; the demos give {positives} "
                         f"positive and {negatives} negative (did they succeed? is success recorded?)")
    x = torch.cat([frames_to_tensor(f, cfg.size) for f in data.frames])
    y = torch.from_numpy(np.concatenate(data.labels).astype(np.int64))
    pos_idx, neg_idx = torch.nonzero(y == 1)[:, 0], torch.nonzero(y == 0)[:, 0]
    model = SuccessClassifier(cfg)
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr)
    half = cfg.batch // 2
    losses: list[float] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.iterations, desc="success classifier", unit="it")
    with TorchThreads(cfg.threads), torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed + 1)
        model.net.train()
        for it in range(cfg.iterations):
            idx = torch.cat([pos_idx[torch.randint(len(pos_idx), (half,))],
                             neg_idx[torch.randint(len(neg_idx), (cfg.batch - half,))]])
            xb = _jitter(random_shift(x[idx], cfg.shift), cfg.jitter)
            target = (y[idx] == 1).float()
            loss = nn.functional.binary_cross_entropy_with_logits(model.net(xb)[:, 0], target)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.item()))
            if bar is not None:
                bar.update(1)
                if it % 50 == 0:
                    bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}")
        model.net.eval()
    if bar is not None:
        bar.close()
    model.report = _report(model, data, losses)
    return model


def _report(model: SuccessClassifier, data: SuccessFrames, losses: list[float]) -> dict[str, Any]:
    """How the classifier does on the frames it was trained on, per class and per demo."""
    threshold = model.config.threshold
    per_demo = []
    hits = {1: [0, 0], 0: [0, 0]}  # label → [right, total]
    for bag, frames, labels in zip(data.bags, data.frames, data.labels, strict=True):
        scores = model.scores(frames)
        for label in (1, 0):
            mask = labels == label
            right = (scores[mask] >= threshold) if label == 1 else (scores[mask] < threshold)
            hits[label][0] += int(right.sum())
            hits[label][1] += int(mask.sum())
        recorded = np.flatnonzero(labels == 1)
        per_demo.append({"bag": Path(bag).name, "frames": len(labels),
                         "recorded_success": int(recorded[0]) if len(recorded) else None,
                         "declared": first_declared(scores, threshold)})
    return {
        "positives": hits[1][1], "negatives": hits[0][1],
        "positive_recall": hits[1][0] / max(hits[1][1], 1), "negative_accuracy": hits[0][0] / max(hits[0][1], 1),
        "final_loss": float(np.mean(losses[-50:])) if losses else None, "demos": per_demo,
    }
