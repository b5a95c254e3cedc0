"""success_classifier → success as real processes: the classifier's score on each image becomes the success."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flora.learning.success_classifier import SuccessClassifier, SuccessFrames, label_frames, train_success_classifier
from flora_msgs_py import convert, sensors
from tests.integration.ros_harness import launch, node_log
from tests.unit.learning.test_success_classifier import SMALL, _demo, _frame

pytestmark = pytest.mark.slow
STEP_NS = 100_000_000


def test_scores_of_each_image_drive_the_success_node(tmp_path: Path, ros_env: dict, participant) -> None:
    from flora_msgs.msg import SuccessSignal
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float32

    rng = np.random.default_rng(0)
    demos = [_demo(16, rng) for _ in range(3)]
    model = train_success_classifier(SuccessFrames([f for f, _ in demos], [label_frames(s, 2) for _, s in demos],
                                                   ["a", "b", "c"]), SMALL)
    path = model.save(tmp_path / "success.pt")
    launcher = participant.watch(launch([
        {"name": "success_classifier", "module": "flora_nodes.success_classifier", "parameters": {"model": str(path)}},
        {"name": "success", "module": "flora_nodes.success",
         "parameters": {"source": "classifier", "classifier_type": "float32", "clock": "camera"}},
    ], tmp_path / "logs", ros_env))
    try:
        scores = participant.record(Float32, "/flora/classifier/success")
        signals = participant.record(SuccessSignal, "/flora/success")
        images = participant.publisher(Image, "/camera/camera/color/image_raw")
        participant.spin_until(lambda: images.get_subscription_count() >= 2, 60, "the classifier and success nodes")
        stamp = STEP_NS

        def send_until(done: bool, accepted) -> np.ndarray:
            nonlocal stamp
            rgb = _frame(done, rng)
            for _ in range(60):  # best-effort subscribers: send again (a new frame) until answered
                stamp += STEP_NS
                images.publish(convert.to_ros("sensor_msgs/msg/Image", sensors.rgb_image_fields(rgb, stamp, "cam")))
                participant.spin_for(0.3)
                if accepted():
                    return rgb
            raise TimeoutError(f"no answer to {'success' if done else 'ordinary'} frames")

        rgb = send_until(False, lambda: bool(scores) and bool(signals))
        assert scores[-1].data == pytest.approx(SuccessClassifier.load(path).score(rgb), abs=1e-5)
        assert scores[-1].data < 0.5 and not any(s.success for s in signals)
        send_until(True, lambda: any(s.success for s in signals))
        assert scores[-1].data >= 0.5
        assert "success at step" in node_log(launcher, "success")
    finally:
        launcher.stop()


def test_a_missing_model_fails_at_startup_naming_it(tmp_path: Path, ros_env: dict, participant) -> None:
    failing = launch([{"name": "success_classifier", "module": "flora_nodes.success_classifier",
                       "parameters": {"model": str(tmp_path / "none.pt")}}], tmp_path / "logs", ros_env)
    try:
        failure = failing.wait(timeout_s=60)
        assert failure is not None and "none.pt" in failure, failure
    finally:
        failing.stop()
