"""The success classifier: labels from the recorded success, training, the file, and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.learning.success_classifier import (
    SuccessClassifier,
    SuccessClassifierConfig,
    SuccessFrames,
    first_declared,
    frames_from_bags,
    label_frames,
    train_success_classifier,
    verdicts,
)

STEP_NS = 100_000_000
SMALL = SuccessClassifierConfig(size=16, width=4, iterations=200, batch=16, shift=1, jitter=0.05)


def test_labels_leave_out_the_frames_just_before_the_first_success() -> None:
    flags = np.array([0, 0, 0, 0, 0, 0, 1, 1], bool)
    assert label_frames(flags, 2).tolist() == [0, 0, 0, 0, -1, -1, 1, 1]
    assert label_frames(flags, 0).tolist() == [0, 0, 0, 0, 0, 0, 1, 1]
    assert label_frames(flags, 10).tolist() == [-1, -1, -1, -1, -1, -1, 1, 1]
    assert label_frames(np.zeros(3, bool), 2).tolist() == [0, 0, 0]  # a failed demo: negatives only


def test_first_declared_is_the_first_frame_at_the_threshold() -> None:
    assert first_declared(np.array([0.1, 0.49, 0.5, 0.9]), 0.5) == 2
    assert first_declared(np.array([0.1, 0.2]), 0.5) is None


def test_verdicts_need_frames_in_a_row_and_drop_with_the_score() -> None:
    scores = np.array([0.9, 0.1, 0.6, 0.7, 0.8, 0.2, 0.9])
    assert verdicts(scores, 0.5).tolist() == [True, False, True, True, True, False, True]
    assert verdicts(scores, 0.5, frames=2).tolist() == [False, False, False, True, True, False, False]
    assert first_declared(scores, 0.5, frames=3) == 4
    assert first_declared(scores, 0.5, frames=4) is None
    with pytest.raises(ValueError, match="frames"):
        verdicts(scores, 0.5, frames=0)


def _frame(done: bool, rng: np.random.Generator) -> np.ndarray:
    """A noisy grey scene; success shows as a bright patch in one corner (a lid up, say)."""
    img = rng.integers(60, 120, (32, 32, 3)).astype(np.uint8)
    if done:
        img[2:12, 2:12] = 250
    return img


def _demo(length: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    flags = np.zeros(length, bool)
    flags[-1] = True
    return np.stack([_frame(f, rng) for f in flags]), flags


def test_it_learns_to_tell_success_frames_from_earlier_ones() -> None:
    rng = np.random.default_rng(0)
    demos = [_demo(20, rng) for _ in range(3)]
    data = SuccessFrames([f for f, _ in demos], [label_frames(s, 2) for _, s in demos], ["a", "b", "c"])
    assert data.counts() == (3, 51)
    model = train_success_classifier(data, SMALL)
    assert model.report["positive_recall"] == 1.0 and model.report["negative_accuracy"] == 1.0
    assert [d["declared"] for d in model.report["demos"]] == [19, 19, 19]
    unseen = np.stack([_frame(i % 2 == 0, rng) for i in range(20)])  # frames it has never seen
    scores = model.scores(unseen)
    assert np.all(scores[0::2] > 0.5) and np.all(scores[1::2] < 0.5), scores
    assert model.success(unseen[0]) and not model.success(unseen[1])


def test_demos_without_a_success_cannot_train_it() -> None:
    rng = np.random.default_rng(1)
    frames = np.stack([_frame(False, rng) for _ in range(5)])
    with pytest.raises(ValueError, match="0 positive and 5 negative"):
        train_success_classifier(SuccessFrames([frames], [np.zeros(5, np.int8)], ["a"]), SMALL)


def test_the_file_round_trips_and_a_wrong_file_is_named(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    frames, flags = _demo(12, rng)
    model = train_success_classifier(SuccessFrames([frames], [label_frames(flags, 1)], ["a"]),
                                     SuccessClassifierConfig(size=16, width=4, iterations=20, batch=8))
    path = model.save(tmp_path / "success.pt")
    again = SuccessClassifier.load(path)
    np.testing.assert_allclose(again.scores(frames), model.scores(frames), rtol=1e-6)
    assert again.config == model.config and again.report == model.report
    import torch

    torch.save({"something": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"other\.pt: not a success classifier"):
        SuccessClassifier.load(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"not torch")
    with pytest.raises(ValueError, match=r"junk\.pt: not a readable success classifier"):
        SuccessClassifier.load(tmp_path / "junk.pt")


def _write_bag(path: Path, frames: np.ndarray, flags: np.ndarray | None) -> Path:
    from flora.bags import BagWriter
    from flora_msgs_py import convert, sensors

    with BagWriter(path) as bag:
        for t, rgb in enumerate(frames):
            stamp = (t + 1) * STEP_NS
            bag.write("/camera/camera/color/image_raw", "sensor_msgs/msg/Image",
                      sensors.rgb_image_fields(rgb, stamp, "camera"), stamp)
            if flags is not None and t % 2 == 0:  # the signal comes every other frame: sampled and held
                bag.write("/flora/success", "flora_msgs/msg/SuccessSignal",
                          convert.success_signal_fields(bool(flags[t]), "sim", stamp, 1, t), stamp)
    return path


def test_frames_and_labels_come_from_the_bags(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    frames = np.stack([_frame(t >= 6, rng) for t in range(8)])
    flags = np.arange(8) >= 6
    data = frames_from_bags([_write_bag(tmp_path / "demo.mcap", frames, flags)], margin_steps=2)
    np.testing.assert_array_equal(data.frames[0], frames)
    assert data.labels[0].tolist() == [0, 0, 0, 0, -1, -1, 1, 1]  # frame 7 holds frame 6's signal
    with pytest.raises(ValueError, match=r"nosignal\.mcap: no success signal"):
        frames_from_bags([_write_bag(tmp_path / "nosignal.mcap", frames, None)])
    (tmp_path / "cut.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 10)
    with pytest.raises(ValueError, match=r"cut\.mcap"):
        frames_from_bags([tmp_path / "cut.mcap"])
