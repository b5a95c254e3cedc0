"""Where the sparse task reward R comes from on a robot: four sources, one judge (ROS-free).

In simulation the env knows when the task is done; on hardware nothing does, so the ``success``
node asks one of these sources and answers once per camera frame (it is clocked by the potential
node's PotentialState, so every frame the reward node scores gets its SuccessSignal, stamped with
that frame's stamp):

``operator_topic``
    A person publishes ``std_msgs/Bool`` true on ``/flora/operator/success`` (a foot pedal, a
    button panel, ``ros2 topic pub --once``). Reliable — a person checks the actual task — but it
    needs a person watching every episode, and their reaction time puts the success a few frames
    late.
``operator_key``
    The same, from a key on the terminal the node runs in (``s`` or Enter). No extra hardware.
``potential_dwell``
    Success once the learned potential has stayed at its final milestone (φ ≥ φ_max of the reward
    artifact, or a given threshold) for ``dwell_s`` of camera time. Free and unattended, but it
    trusts the very reward it is meant to check: a policy that games the potential (reward hacking,
    a tracker that locks onto the wrong object) also games its success, and RL will find such a
    policy if one exists. Use it with a person spot-checking, or only once the reward is trusted.
``classifier``
    An external success classifier publishes ``std_msgs/Bool`` or ``std_msgs/Float32`` (a score,
    success at ≥ ``threshold``). Unattended and independent of the reward, but it needs a trained
    model (and data to train it), and its false positives become reward too. Its verdict is the
    frame's own, not held: once its score has been at or above the threshold on
    ``classifier_frames`` images in a row, and for as long as it stays there. Why not held: the
    reward node's ``confirm_success`` counts a success only on a frame the program puts in its last
    stage, and a held verdict would let a false positive early in the episode be confirmed by any
    later frame — the classifier and the program must agree on the same frame, as
    ``bench/rl_sim.py --success classifier --confirm-success`` measures it.

Any other source's success holds for the rest of the episode (the reward node ends the episode on
it); a new episode number starts afresh, so a press meant for one episode never leaks into the next.
Frames on which the program failed (``valid`` false) break a dwell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NS_PER_S = 1_000_000_000
SOURCES = ("operator_topic", "operator_key", "potential_dwell", "classifier")
CLASSIFIER_TYPES = ("bool", "float32")
CLOCKS = ("potential", "camera")


@dataclass(frozen=True)
class SuccessConfig:
    """How success is judged (the ``success`` node's parameters come from these fields)."""

    source: str = "operator_topic"
    """One of operator_topic, operator_key, potential_dwell, classifier."""
    dwell_s: float = 1.0
    """potential_dwell: seconds of camera time the final milestone must hold."""
    final_potential: float = 0.0
    """potential_dwell: the potential that counts as the final milestone; 0 = the artifact's φ_max."""
    artifact: str = ""
    """potential_dwell: reward artifact giving φ_max (needed unless final_potential is set)."""
    classifier_topic: str = "/flora/classifier/success"
    """classifier: where the classifier publishes."""
    classifier_type: str = "bool"
    """classifier: std_msgs type on that topic, "bool" or "float32" (a score)."""
    classifier_threshold: float = 0.5
    """classifier: a score at or above this is success (a Bool true counts as 1)."""
    classifier_max_age_s: float = 1.0
    """classifier: a value older than this (wall clock) is ignored: a dead classifier declares nothing."""
    classifier_frames: int = 1
    """classifier: outputs in a row (one per image it scores) at or above the threshold before it declares success."""
    clock: str = "potential"
    """Which frames get a signal: "potential" (PotentialState, the frames the reward node scores) or "camera"
    (colour images, for recording demonstrations before any reward exists; episodes from EpisodeEvent)."""
    camera_topic: str = "/camera/camera/color/image_raw"
    """clock camera: the colour image topic."""

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {', '.join(SOURCES)}; got {self.source!r}")
        if self.classifier_type not in CLASSIFIER_TYPES:
            raise ValueError(f"classifier_type must be one of {', '.join(CLASSIFIER_TYPES)}; "
                             f"got {self.classifier_type!r}")
        for name in ("dwell_s", "classifier_max_age_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        if self.classifier_frames < 1:
            raise ValueError(f"classifier_frames must be >= 1, got {self.classifier_frames}")
        if not math.isfinite(self.final_potential) or self.final_potential < 0:
            raise ValueError(f"final_potential must be >= 0 (0: the artifact's phi_max), got {self.final_potential}")
        if self.clock not in CLOCKS:
            raise ValueError(f"clock must be one of {', '.join(CLOCKS)}; got {self.clock!r}")
        if self.source == "potential_dwell" and self.clock != "potential":
            raise ValueError("source potential_dwell needs clock 'potential' (it reads the potential of each frame)")
        if self.source == "potential_dwell" and self.final_potential == 0 and not self.artifact:
            raise ValueError("source potential_dwell needs the reward artifact (parameter 'artifact') for its "
                             "final milestone, or an explicit final_potential")


def parse_operator_key(line: str) -> bool:
    """Whether a line typed on the terminal declares success: ``s`` / ``y`` / an empty line (Enter)."""
    text = line.strip().lower()
    return text in ("", "s", "y", "success", "yes")


class SuccessJudge:
    """Success of the current episode from one source; ``frame`` is called once per camera frame."""

    def __init__(self, config: SuccessConfig, final_potential: float | None = None) -> None:
        self.config = config
        self.final_potential = final_potential if final_potential is not None else config.final_potential
        if config.source == "potential_dwell" and not self.final_potential > 0:
            raise ValueError(f"potential_dwell needs a positive final potential, got {self.final_potential}")
        self.episode: int | None = None
        self.success = False
        self.declared_at_step: int | None = None
        self._operator = False
        self._dwell_start_ns: int | None = None
        self._classifier: tuple[float, float] | None = None  # (value, wall time it arrived)
        self._classifier_run = 0  # outputs in a row at or above the threshold (this episode)

    def operator(self, declared: bool) -> None:
        """The operator's signal (topic or key): true declares the current episode successful."""
        if declared and self.config.source in ("operator_topic", "operator_key"):
            self._operator = True

    def classifier(self, value: float, now: float) -> None:
        """A classifier output (Bool as 0/1, or a score) arriving at wall time ``now``."""
        if math.isfinite(value):
            self._classifier = (float(value), now)
            self._classifier_run = self._classifier_run + 1 if value >= self.config.classifier_threshold else 0

    def frame(self, episode: int, step: int, stamp_ns: int, potential: float, valid: bool = True,
              now: float = 0.0) -> bool:
        """Success as of this frame (``now``: wall time, for the classifier's staleness)."""
        if episode != self.episode:
            self.start(episode)
        if self.success:
            return True
        source = self.config.source
        if source == "classifier":
            return self._classify(step, now)
        if source in ("operator_topic", "operator_key"):
            hit = self._operator
        else:
            hit = self._dwell(stamp_ns, potential, valid)
        if hit:
            self.success = True
            self.declared_at_step = step
        return self.success

    def _classify(self, step: int, now: float) -> bool:
        fresh = self._classifier is not None and now - self._classifier[1] <= self.config.classifier_max_age_s
        verdict = fresh and self._classifier_run >= self.config.classifier_frames  # the run ends below threshold
        if verdict and self.declared_at_step is None:
            self.declared_at_step = step  # the first frame it declared success on
        return verdict

    def _dwell(self, stamp_ns: int, potential: float, valid: bool) -> bool:
        if not (valid and math.isfinite(potential) and potential >= self.final_potential):
            self._dwell_start_ns = None
            return False
        if self._dwell_start_ns is None:
            self._dwell_start_ns = stamp_ns
        return (stamp_ns - self._dwell_start_ns) / NS_PER_S >= self.config.dwell_s

    def start(self, episode: int) -> None:
        """Judge ``episode`` from now on, afresh (its first frame does this itself; call it to feed the
        classifier's outputs of that episode before its first frame is judged)."""
        self.episode = episode
        self.success = False
        self.declared_at_step = None
        self._operator = False  # a press for the last episode does not count for this one
        self._dwell_start_ns = None
        self._classifier_run = 0
