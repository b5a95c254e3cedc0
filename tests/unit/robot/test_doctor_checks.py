"""flora doctor's checks on plain data: environment, limits, reward artifact, live topics and camera_info."""

from __future__ import annotations

from pathlib import Path

import yaml

from flora.robot import doctor
from flora.robot.config import RobotConfig
from flora.robot.doctor import FAIL, OK, WARN, TopicSample
from tests.unit.test_reward import FRAGILE, REACH, artifact

ROOT = Path(__file__).resolve().parents[3]
SIM = ROOT / "config" / "robots" / "sim_realtime.yaml"
FR3 = ROOT / "config" / "robots" / "fr3_realsense_d435.yaml"


def levels(checks: list, name: str) -> list[str]:
    return [c.level for c in checks if c.name == name]


def test_environment() -> None:
    good = doctor.check_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "7"})
    assert doctor.worst(good) == OK
    bare = doctor.check_environment({})
    assert levels(bare, "discovery range") == [WARN] and levels(bare, "domain id") == [WARN]
    bad = doctor.check_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_DOMAIN_ID": "300",
                                    "ROS_LOCALHOST_ONLY": "1", "FASTRTPS_DEFAULT_PROFILES_FILE": "/nope.xml"})
    assert levels(bad, "discovery range") == [FAIL, WARN] and levels(bad, "domain id") == [FAIL]
    assert levels(bad, "rmw")[-1] == FAIL and doctor.exit_code(bad) == 1 and doctor.exit_code(bare) == 0


def test_imports_and_franka_msgs() -> None:
    def importer(name: str) -> None:
        if name == "missing":
            raise ModuleNotFoundError("No module named 'missing'")

    checks = doctor.check_imports({"present": "-", "missing": "install it"}, importer)
    assert [c.level for c in checks] == [OK, FAIL] and "install it" in checks[1].message
    fr3 = RobotConfig.load(FR3)
    assert doctor.check_franka_msgs(fr3, lambda name: None)[0].level == FAIL
    assert doctor.check_franka_msgs(fr3, lambda name: object())[0].level == OK
    assert doctor.check_franka_msgs(RobotConfig.load(SIM)) == []  # the sim profile does not need it


def test_limits_warn_on_what_is_legal_but_risky() -> None:
    assert doctor.worst(doctor.check_limits(RobotConfig.load(FR3))) == OK
    raw = yaml.safe_load(FR3.read_text())
    raw["limits"].update(max_step_translation=0.2, watchdog_timeout_s=2.0, table_clearance=0.0,
                         workspace_high=[3.0, 0.3, 0.45])
    checks = doctor.check_limits(RobotConfig.from_dict(raw))
    for name in ("max_step_translation", "watchdog_timeout_s", "workspace box", "table"):
        assert WARN in levels(checks, name), name


def test_reward_artifact(tmp_path: Path) -> None:
    config = RobotConfig.load(SIM)
    assert levels(doctor.check_reward(config), "reward artifact") == [WARN]  # none set
    assert doctor.check_reward(config, str(tmp_path / "nope.yaml"))[0].level == FAIL
    good = doctor.check_reward(config, str(artifact(REACH).save(tmp_path / "reach.yaml")))
    assert [c.level for c in good] == [OK, OK]
    # FRAGILE returns NaN within 7 cm of the object: the check runs the program, so with the object near it says so.
    near = FRAGILE.replace('theta["goal"] + 0.05', 'theta["goal"] + 0.5')
    fragile = doctor.check_reward(config, str(artifact(near).save(tmp_path / "fragile.yaml")))
    assert [c.level for c in fragile] == [OK, WARN] and "ran, but" in fragile[1].message


def test_a_classifier_success_source_wants_the_programs_confirmation() -> None:
    raw = yaml.safe_load(SIM.read_text())
    assert doctor.check_success_confirmation(RobotConfig.from_dict(raw)).level == OK  # a person's success
    raw["success"] = {"source": "classifier"}
    check = doctor.check_success_confirmation(RobotConfig.from_dict(raw))
    assert check.level == WARN and "reward.confirm_success: true" in check.message
    raw["reward"] = {**(raw.get("reward") or {}), "confirm_success": True}
    raw["success"]["classifier_frames"] = 2
    check = doctor.check_success_confirmation(RobotConfig.from_dict(raw))
    assert check.level == OK and "over 2 classifier output(s) in a row" in check.message


def sample(topic: str, type_name: str, rate_hz: float, n: int = 20, last: dict | None = None) -> TopicSample:
    stamps = [i / rate_hz for i in range(n)] if rate_hz else []
    return TopicSample(topic, type_name, (type_name,), stamps, 2.0, last)


def live(config: RobotConfig, rate: float = 10.0, info: dict | None = None, image: dict | None = None) -> dict:
    samples = {}
    for topic, (type_name, _) in config.expected_topics().items():
        last = info if type_name.endswith("CameraInfo") else image if type_name.endswith("Image") else {}
        samples[topic] = sample(topic, type_name, rate, last=last)
    return samples


INFO = {"k": [100.0, 0.0, 32.0, 0.0, 100.0, 32.0, 0.0, 0.0, 1.0], "width": 64, "height": 64}


def test_topics_rates_and_types() -> None:
    config = RobotConfig.load(SIM)  # expects 10 Hz everywhere
    samples = live(config, 10.0, INFO, {"width": 64, "height": 64})
    assert doctor.worst(doctor.check_topics(config, samples)) == OK
    color = config.camera.topics.color
    samples[color] = sample(color, "sensor_msgs/msg/Image", 4.0)
    pose = config.driver.topics.current_pose
    samples[pose] = TopicSample(pose, "geometry_msgs/msg/PoseStamped", ("geometry_msgs/msg/Pose",))
    samples.pop(config.driver.topics.joint_states)
    info = config.camera.topics.camera_info
    samples[info] = TopicSample(info, "sensor_msgs/msg/CameraInfo", ("sensor_msgs/msg/CameraInfo",), [], 2.0)
    checks = {c.name: c for c in doctor.check_topics(config, samples)}
    assert checks[f"topic {color}"].level == WARN and "4.0 Hz" in checks[f"topic {color}"].message
    assert checks[f"topic {pose}"].level == FAIL and "geometry_msgs/msg/Pose" in checks[f"topic {pose}"].message
    assert "nobody publishes" in checks[f"topic {config.driver.topics.joint_states}"].message
    assert "no message" in checks[f"topic {info}"].message


def test_camera_intrinsics() -> None:
    config = RobotConfig.load(SIM)
    assert doctor.check_camera(config, live(config, 10.0, INFO, {"width": 64, "height": 64}))[0].level == OK
    uncalibrated = {**INFO, "k": [0.0] * 9}
    message = doctor.check_camera(config, live(config, 10.0, uncalibrated, {"width": 64, "height": 64}))[0].message
    assert "fx = 0.0" in message and "not calibrated" in message
    mismatch = doctor.check_camera(config, live(config, 10.0, INFO, {"width": 640, "height": 480}))[0]
    assert mismatch.level == FAIL and "640×480 but camera_info says 64×64" in mismatch.message
    off_centre = {**INFO, "k": [100.0, 0.0, 90.0, 0.0, 100.0, 32.0, 0.0, 0.0, 1.0]}
    assert "principal point" in doctor.check_camera(config, live(config, 10.0, off_centre, None))[0].message
    assert doctor.check_camera(config, {})[0].level == FAIL
