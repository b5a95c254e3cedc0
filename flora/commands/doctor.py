"""``flora doctor``: check a robot PC's setup — ROS environment, interfaces, live topics and rates, camera
intrinsics, reward artifact, limits — and say what is wrong in plain words. One line per check
(OK / WARN / FAIL); exit code 0 when nothing failed, 1 otherwise."""

from __future__ import annotations

import argparse
import importlib
import os
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("doctor", help="check a robot PC's ROS setup, topics, camera, reward and limits",
                                   description=__doc__)
    parser.add_argument("--config", type=Path, default=None, metavar="SETUP.yaml",
                        help="robot config (config/robots/*.yaml); without it only the environment is checked")
    parser.add_argument("--timeout", type=float, default=3.0, metavar="S",
                        help="seconds to wait for topics to appear, and again to measure their rates (default 3)")
    parser.add_argument("--artifact", default=None, help="reward artifact to check instead of the config's")
    parser.set_defaults(run=run)


IMPORTS = {
    "rclpy": "install the ROS 2 Jazzy wheels (make setup) or source /opt/ros/jazzy/setup.bash",
    "flora_msgs.msg": "build the interfaces: python -m flora_msgs_py.build (pip) or colcon build in ros_ws and "
                      "source ros_ws/install/setup.bash",
}


def run(args: argparse.Namespace) -> int:
    from flora.robot import doctor
    from flora.robot.config import RobotConfig, RobotConfigError

    if not args.timeout > 0:
        raise SystemExit(f"--timeout must be positive, got {args.timeout}")
    from launch_scripts.fastdds_shm import stale_segments

    checks = doctor.check_environment(os.environ)
    stale = stale_segments()
    checks.append(doctor.check_shared_memory(stale.count, stale.bytes))
    checks += doctor.check_imports(IMPORTS, importlib.import_module)
    ros_ok = all(c.level == doctor.OK for c in checks if c.name.startswith("import "))
    config = None
    if args.config is None:
        checks.append(doctor.Check("config", doctor.WARN, "no --config given: topics, camera, reward and limits "
                                   "not checked (see config/robots/)"))
    else:
        try:
            config = RobotConfig.load(args.config)
        except RobotConfigError as exc:
            checks.append(doctor.Check("config", doctor.FAIL, str(exc)))
        else:
            checks.append(doctor.Check("config", doctor.OK, f"{args.config}: {config.name}, profile {config.profile}, "
                                       f"gripper {config.gripper_mode}, success from {config.success.source}"))
    if config is not None:
        checks += doctor.check_limits(config)
        checks += doctor.check_franka_msgs(config)
        checks += doctor.check_reward(config, args.artifact)
        checks.append(doctor.check_success_confirmation(config))
        if ros_ok:
            from flora_nodes.doctor_probe import probe

            expected = {topic: type_name for topic, (type_name, _) in config.expected_topics().items()}
            samples = probe(expected, window_s=args.timeout, discovery_s=args.timeout)
            checks += doctor.check_topics(config, samples)
            checks += doctor.check_camera(config, samples)
    for check in checks:
        print(check.line())
    counts = {level: sum(c.level == level for c in checks) for level in (doctor.OK, doctor.WARN, doctor.FAIL)}
    print(f"\n{counts[doctor.OK]} ok, {counts[doctor.WARN]} warnings, {counts[doctor.FAIL]} failures")
    return doctor.exit_code(checks)
