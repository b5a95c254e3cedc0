"""VLM stage labels against a local OpenAI-compatible server that really looks at the images it is sent.

Each synthetic frame encodes its true stage in its red channel and its time step in its green
channel; the fake VLM (FakeChatServer on 127.0.0.1) decodes the base64 images of each request with
OpenCV and answers from the red channel, so what comes back tests the real encoding, shuffling,
mapping back, voting and interpolation.
"""

from __future__ import annotations

import base64
import itertools
import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from flora.learning.task_spec import TaskSpec
from flora.learning.vlm_labels import (
    VLMLabelConfig,
    VLMLabelError,
    aggregate_votes,
    encode_image,
    label_demos,
    parse_stage_reply,
    vlm_labels,
)
from tests.builders import pick_and_lift
from tests.unit.learning.test_llm_client import FakeChatServer, Reply

SPEC = TaskSpec.from_dict({"task": "t", "description": "Reach, grasp, lift.", "rois": ["gripper", "object"],
                           "subtasks": ["reach", "grasp", "lift"]})
BOUNDARIES = (13, 27)  # first steps of stages 1 and 2


def truth(length: int = 40) -> np.ndarray:
    return np.searchsorted(np.array(BOUNDARIES), np.arange(length), side="right")


def frames(length: int = 40, size: int = 24) -> list[np.ndarray]:
    out = []
    for t, stage in enumerate(truth(length)):
        image = np.zeros((size, size, 3), dtype=np.uint8)
        image[..., 0] = 40 + 80 * stage  # red: the stage
        image[..., 1] = 5 * t  # green: the time step (to see the shuffling)
        out.append(image)
    return out


def shown_frames(body: dict) -> list[tuple[int, int]]:
    """(stage, step) of each 'Frame i' image in a request, in the order shown (the reference skipped)."""
    parts = body["messages"][1]["content"]
    out = []
    for label, image in itertools.pairwise(parts):
        if label.get("type") == "text" and label["text"].startswith("Frame ") and image.get("type") == "image_url":
            url = image["image_url"]["url"]
            assert url.startswith("data:image/png;base64,")
            bgr = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
            red, green = int(bgr[..., 2].mean()), int(bgr[..., 1].mean())
            out.append(((red - 40) // 80, green // 5))
    return out


def vlm(answer: Callable[[int, list[tuple[int, int]]], str] | None = None) -> Callable[[dict, int], Reply]:
    """A fake VLM: ``answer(request index, [(stage, step), ...]) -> reply text``; by default the truth."""

    def script(body: dict, index: int) -> Reply:
        shown = shown_frames(body)
        if answer is None:
            return Reply(contents=(json.dumps({"stages": [s for s, _ in shown]}),))
        return Reply(contents=(answer(index, shown),))

    return script


def test_labels_come_back_right_for_every_step() -> None:
    demos = [frames(40), frames(31)]
    with FakeChatServer(vlm()) as server:
        result = label_demos(demos, SPEC, server.client(), config=VLMLabelConfig(samples_per_demo=40), seed=0)
    np.testing.assert_array_equal(result.labels[0], truth(40))
    np.testing.assert_array_equal(result.labels[1], truth(31))
    assert result.stats.invalid_replies == 0 and result.stats.agreement == 1.0
    assert all(lab.dtype == np.int64 for lab in result.labels)
    # Every sampled frame was shown once per vote.
    assert result.votes[0].sum(axis=1).tolist() == [3] * 40


def test_sampled_frames_are_interpolated_to_every_step() -> None:
    with FakeChatServer(vlm()) as server:
        result = label_demos([frames(40)], SPEC, server.client(), config=VLMLabelConfig(samples_per_demo=10))
    labels, sampled = result.labels[0], result.sampled[0]
    assert sampled[0] == 0 and sampled[-1] == 39 and len(sampled) == 10
    wrong = np.flatnonzero(labels != truth(40))
    gap = int(np.max(np.diff(sampled)))
    assert all(min(abs(w - b) for b in BOUNDARIES) <= gap for w in wrong)  # only next to a stage boundary
    assert np.all(np.diff(labels) >= 0)


def test_frames_are_shuffled_differently_for_each_vote_and_mapped_back() -> None:
    with FakeChatServer(vlm()) as server:
        label_demos([frames(16)], SPEC, server.client(),
                    config=VLMLabelConfig(samples_per_demo=16, frames_per_query=16, votes=3), seed=1)
    orders = [[step for _, step in shown_frames(body)] for body in server.requests]
    assert len(orders) == 3 and all(sorted(o) == list(range(16)) for o in orders)
    assert all(o != list(range(16)) for o in orders) and len({tuple(o) for o in orders}) == 3
    text = server.requests[0]["messages"][1]["content"][0]["text"]
    assert "shuffled" in text and "0: reach" in text and '{"stages"' in text


def test_majority_voting_outvotes_a_wrong_pass() -> None:
    def one_bad_vote(index: int, shown: list[tuple[int, int]]) -> str:
        # Requests 0-1 are vote 1 (2 queries of 8 frames): every answer shifted by one stage.
        shift = 1 if index < 2 else 0
        return json.dumps({"stages": [(s + shift) % 3 for s, _ in shown]})

    with FakeChatServer(vlm(one_bad_vote)) as server:
        result = label_demos([frames(16)], SPEC, server.client(), config=VLMLabelConfig(samples_per_demo=16))
    np.testing.assert_array_equal(result.labels[0], truth(16))
    assert result.stats.agreement == pytest.approx(2 / 3)


def test_monotone_labels_overrule_a_stage_that_comes_back() -> None:
    def confused_at_step_30(index: int, shown: list[tuple[int, int]]) -> str:
        return json.dumps({"stages": [0 if t == 30 else s for s, t in shown]})  # unanimous, and wrong

    cfg = VLMLabelConfig(samples_per_demo=40)
    with FakeChatServer(vlm(confused_at_step_30)) as server:
        monotone = vlm_labels([frames(40)], SPEC, server.client(), config=cfg)[0]
        raw = vlm_labels([frames(40)], SPEC, server.client(), config=VLMLabelConfig(samples_per_demo=40,
                                                                                    monotone=False))[0]
    np.testing.assert_array_equal(monotone, truth(40))
    assert raw[30] == 0 and np.count_nonzero(raw != truth(40)) == 1


BAD = ["I think the robot is reaching in all of these.", '{"stages": [0, 1]}', '{"stages": [0, 1, 2, 7, 0, 0, 0, 0]}',
       '{"stages": ["reach", "fly", "lift", 0, 0, 0, 0, 0]}', "{'stages': oops", "[]"]


@pytest.mark.parametrize("bad", BAD)
def test_invalid_replies_are_counted_and_asked_again(bad: str) -> None:
    def first_try_bad(index: int, shown: list[tuple[int, int]]) -> str:
        return bad if index % 2 == 0 else json.dumps({"stages": [s for s, _ in shown]})

    with FakeChatServer(vlm(first_try_bad)) as server:
        result = label_demos([frames(16)], SPEC, server.client(), config=VLMLabelConfig(samples_per_demo=16))
    np.testing.assert_array_equal(result.labels[0], truth(16))
    stats = result.stats
    assert stats.queries == 6 and stats.requests == 12 and stats.invalid_replies == 6
    assert stats.skipped_queries == 0 and len(stats.reasons) == 6


def test_a_query_that_stays_unreadable_is_skipped_and_the_other_votes_decide() -> None:
    def vote_two_broken(index: int, shown: list[tuple[int, int]]) -> str:
        return "no idea" if index in (2, 3, 4, 5) else json.dumps({"stages": [s for s, _ in shown]})

    with FakeChatServer(vlm(vote_two_broken)) as server:
        result = label_demos([frames(16)], SPEC, server.client(),
                             config=VLMLabelConfig(samples_per_demo=16, max_attempts=2))
    np.testing.assert_array_equal(result.labels[0], truth(16))
    assert result.stats.skipped_queries == 2 and result.stats.invalid_replies == 4


def test_timeouts_are_counted_and_the_remaining_votes_still_label() -> None:
    def script(body: dict, index: int) -> Reply:
        if index == 0:
            return Reply(delay_s=30.0)
        return Reply(contents=(json.dumps({"stages": [s for s, _ in shown_frames(body)]}),))

    with FakeChatServer(script) as server:
        result = label_demos([frames(16)], SPEC, server.client(timeout_s=0.3, max_retries=0),
                             config=VLMLabelConfig(samples_per_demo=16))
    np.testing.assert_array_equal(result.labels[0], truth(16))
    assert result.stats.failed_requests == 1 and "no reply" in result.stats.reasons[0]


def test_no_usable_answer_or_a_refusing_endpoint_is_a_clear_error() -> None:
    with FakeChatServer(vlm(lambda i, shown: "cannot see images")) as server, \
            pytest.raises(VLMLabelError, match="no usable answer"):
        vlm_labels([frames(8)], SPEC, server.client())
    with FakeChatServer([Reply(status=400, body={"error": {"message": "model does not support images"}})]) as server:
        with pytest.raises(VLMLabelError, match="does not support images"):
            vlm_labels([frames(8)], SPEC, server.client())
        assert len(server.requests) == 1


def test_without_an_endpoint_the_error_says_how_to_configure_one(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("FLORA_VLM_BASE_URL", "FLORA_LLM_BASE_URL", "OPENAI_BASE_URL"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(VLMLabelError, match="FLORA_VLM_BASE_URL"):
        vlm_labels([frames(8)], SPEC)


def test_parse_stage_reply_accepts_the_usual_shapes() -> None:
    assert parse_stage_reply('Sure!\n```json\n{"stages": [0, 2, 1]}\n```', 3, SPEC) == [0, 2, 1]
    assert parse_stage_reply("[1, 1, 2]", 3, SPEC) == [1, 1, 2]
    assert parse_stage_reply('{"Frame 2": "grasp", "Frame 1": "reach", "Frame 3": 2.0}', 3, SPEC) == [0, 1, 2]
    assert parse_stage_reply('{"stages": ["0", "LIFT", 1]}', 3, SPEC) == [0, 2, 1]
    for bad, why in [('{"stages": [0, 1]}', "expected 3"), ('{"stages": [0, 1, 3]}', "outside"),
                     ('{"stages": [0, true, 1]}', "not an index"), ("nothing", "no JSON")]:
        with pytest.raises(ValueError, match=why):
            parse_stage_reply(bad, 3, SPEC)


def test_aggregate_prefers_the_confident_frame_when_order_must_be_restored() -> None:
    votes = np.array([[3, 0, 0], [1, 2, 0], [3, 0, 0], [0, 3, 0], [0, 0, 3]])  # frame 1's weak "1" breaks order
    np.testing.assert_array_equal(aggregate_votes(votes), [0, 0, 0, 1, 2])
    np.testing.assert_array_equal(aggregate_votes(votes, monotone=False), [0, 1, 0, 1, 2])
    unvoted = np.array([[3, 0, 0], [0, 0, 0], [0, 3, 0]])
    assert aggregate_votes(unvoted, monotone=False).tolist() == [0, 0, 1]


def test_images_keep_their_colours_and_large_frames_are_downscaled() -> None:
    rgb = np.zeros((600, 800, 3), dtype=np.uint8)
    rgb[..., 0] = 255  # pure red
    for fmt in ("png", "jpeg"):
        url = encode_image(rgb, fmt, max_side=200)
        assert url.startswith(f"data:image/{fmt};base64,")
        bgr = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
        assert bgr.shape == (150, 200, 3) and bgr[..., 2].mean() > 250 and bgr[..., 0].mean() < 5
    with pytest.raises(VLMLabelError):
        encode_image(np.zeros((4, 4, 2), dtype=np.uint8))


def bag_demo(tmp_path: Path, length: int = 20):
    """A Demo whose bag holds the colour frames (and nothing else the labeller needs)."""
    from flora.bags import BagWriter
    from flora.learning.dataset import Demo
    from flora.robot.topics import CameraTopics
    from flora_msgs_py.sensors import rgb_image_fields

    stamps = np.arange(length, dtype=np.int64) * 50_000_000 + 10**9
    path = tmp_path / "demo.mcap"
    with BagWriter(path) as bag:
        for image, stamp in zip(frames(length), stamps, strict=True):
            bag.write(CameraTopics().color, "sensor_msgs/msg/Image", rgb_image_fields(image, int(stamp), "cam"),
                      int(stamp))
    return Demo(bag=path, flows=tuple(pick_and_lift(steps=length)), successes=np.zeros(length, dtype=bool),
                stamps_ns=stamps)


def test_demos_read_their_frames_from_the_bag(tmp_path: Path) -> None:
    demo = bag_demo(tmp_path)
    with FakeChatServer(vlm()) as server:
        labels = vlm_labels([demo], SPEC, server.client(), config=VLMLabelConfig(samples_per_demo=20))
    np.testing.assert_array_equal(labels[0], truth(20))


def test_the_vlm_label_source_of_the_learner_uses_the_environment(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from flora.learning.labels import make_labels

    demo = bag_demo(tmp_path, 40)
    with FakeChatServer(vlm()) as server:
        monkeypatch.setenv("FLORA_VLM_BASE_URL", server.base_url)
        monkeypatch.setenv("FLORA_VLM_MODEL", "vision-model")
        labels = make_labels("vlm", [demo], SPEC, seed=0)
    assert server.requests[0]["model"] == "vision-model"
    gap = 40 // 15 + 1  # 16 sampled frames by default: off by at most a sampling gap at each boundary
    wrong = np.flatnonzero(labels[0] != truth(40))
    assert all(min(abs(w - b) for b in BOUNDARIES) <= gap for w in wrong)
