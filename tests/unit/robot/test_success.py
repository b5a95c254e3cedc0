"""The success judge: operator latch per episode, dwell on the final milestone in camera time, classifier."""

from __future__ import annotations

import pytest

from flora.robot.success import NS_PER_S, SuccessConfig, SuccessJudge, parse_operator_key

MS = 1_000_000


def frames(judge: SuccessJudge, episode: int, potentials: list[float], start_ns: int = 0, period_ms: int = 100,
           valid: list[bool] | None = None, now: float = 0.0) -> list[bool]:
    valid = valid or [True] * len(potentials)
    return [judge.frame(episode, i, start_ns + i * period_ms * MS, p, v, now=now)
            for i, (p, v) in enumerate(zip(potentials, valid, strict=True))]


def test_operator_declares_the_current_episode_only() -> None:
    judge = SuccessJudge(SuccessConfig(source="operator_topic"))
    assert frames(judge, 1, [0.0, 0.1]) == [False, False]
    judge.operator(False)
    assert not judge.frame(1, 2, 200 * MS, 0.2)
    judge.operator(True)
    assert judge.frame(1, 3, 300 * MS, 0.2) and judge.declared_at_step == 3
    assert judge.frame(1, 4, 400 * MS, 0.0)  # holds for the rest of the episode
    judge.operator(True)  # pressed again, late: meant for episode 1, which is over
    assert not judge.frame(2, 0, 10 * NS_PER_S, 0.0)


def test_dwell_needs_the_final_milestone_held_for_dwell_s_of_camera_time() -> None:
    judge = SuccessJudge(SuccessConfig(source="potential_dwell", dwell_s=0.3, final_potential=1.0))
    # 10 Hz frames: at 1.0 from frame 2 on; 0.3 s later (frame 5) is the first success.
    assert frames(judge, 1, [0.5, 0.9, 1.0, 1.0, 1.2, 1.0, 1.0]) == [False] * 5 + [True, True]
    assert judge.declared_at_step == 5
    # A dip below the milestone restarts the dwell; so does a frame the program failed on.
    judge = SuccessJudge(SuccessConfig(source="potential_dwell", dwell_s=0.3, final_potential=1.0))
    assert not any(frames(judge, 1, [1.0, 1.0, 1.0, 0.99, 1.0, 1.0, 1.0]))
    assert not any(frames(judge, 2, [1.0, 1.0, 1.0, 1.0, 1.0], start_ns=NS_PER_S,
                          valid=[True, True, False, True, True]))
    # Slower frames: the dwell is time, not a frame count (0.3 s at 4 Hz is two frames later).
    judge = SuccessJudge(SuccessConfig(source="potential_dwell", dwell_s=0.3, final_potential=1.0))
    assert frames(judge, 1, [1.0, 1.0, 1.0], period_ms=250) == [False, False, True]


def test_classifier_threshold_and_staleness() -> None:
    judge = SuccessJudge(SuccessConfig(source="classifier", classifier_threshold=0.8, classifier_max_age_s=1.0))
    judge.classifier(0.79, now=0.0)
    assert not judge.frame(1, 0, 0, 0.0, now=0.1)
    judge.classifier(0.95, now=5.0)
    assert not judge.frame(1, 1, 100 * MS, 0.0, now=6.5)  # stale: the classifier may be dead
    judge.classifier(0.95, now=7.0)
    assert judge.frame(1, 2, 200 * MS, 0.0, now=7.2)
    judge.classifier(float("nan"), now=8.0)  # ignored, not crashing
    other = SuccessJudge(SuccessConfig(source="classifier"))
    other.operator(True)  # the operator has no say when the classifier is the source
    assert not other.frame(1, 0, 0, 0.0)


def test_classifier_verdict_is_the_frames_own_after_classifier_frames_in_a_row() -> None:
    judge = SuccessJudge(SuccessConfig(source="classifier", classifier_frames=2))
    verdicts = []
    for step, score in enumerate([0.2, 0.9, 0.3, 0.9, 0.9, 0.9, 0.4, 0.9]):
        judge.classifier(score, now=float(step))
        verdicts.append(judge.frame(1, step, step * 100 * MS, 0.0, now=float(step)))
    # One frame over the threshold is not enough; two in a row are; a frame under it ends the verdict
    # (not held, so the reward node's confirm_success needs the program's agreement on the same frame).
    assert verdicts == [False, False, False, False, True, True, False, False]
    assert judge.declared_at_step == 4
    judge.classifier(0.9, now=8.0)
    assert not judge.frame(2, 0, 10 * NS_PER_S, 0.0, now=8.0)  # a new episode counts afresh
    assert judge.declared_at_step is None
    # It counts the classifier's outputs, not the frames that see them: one score seen twice is one.
    judge.classifier(0.9, now=9.0)
    assert not judge.frame(2, 1, 10 * NS_PER_S + 100 * MS, 0.0, now=9.0)
    assert not judge.frame(2, 2, 10 * NS_PER_S + 200 * MS, 0.0, now=9.1)
    judge.classifier(0.9, now=9.2)
    assert judge.frame(2, 3, 10 * NS_PER_S + 300 * MS, 0.0, now=9.2)


def test_operator_keys() -> None:
    assert parse_operator_key("\n") and parse_operator_key(" s \n") and parse_operator_key("Y")
    assert not parse_operator_key("n") and not parse_operator_key("q\n")


@pytest.mark.parametrize(("kwargs", "problem"), [
    ({"source": "vibes"}, "source must be one of"),
    ({"source": "potential_dwell"}, "needs the reward artifact"),
    ({"dwell_s": 0.0}, "dwell_s"),
    ({"classifier_type": "int8"}, "classifier_type"),
    ({"classifier_frames": 0}, "classifier_frames"),
    ({"final_potential": -1.0}, "final_potential"),
    ({"clock": "wall"}, "clock must be one of"),
    ({"source": "potential_dwell", "final_potential": 1.0, "clock": "camera"}, "needs clock 'potential'"),
])
def test_bad_config_names_the_problem(kwargs: dict, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        SuccessConfig(**kwargs)
