"""``flora info``: what this installation has — versions, ROS, flora_msgs, rendering, discovery range."""

from __future__ import annotations

import argparse
import importlib
import os
import platform


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("info", help="show versions and what this installation can run")
    parser.set_defaults(run=run)


def _version(module_name: str) -> str:
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure is worth reporting, not raising
        return f"not available ({type(exc).__name__}: {exc})"
    return str(getattr(module, "__version__", "installed"))


def run(args: argparse.Namespace) -> int:
    import flora

    rows = [
        ("flora", flora.__version__),
        ("python", platform.python_version()),
        ("numpy", _version("numpy")),
        ("torch", _version("torch")),
        ("mujoco", _version("mujoco")),
        ("opencv", _version("cv2")),
        ("rclpy", _version("rclpy")),
        ("flora_msgs", _version("flora_msgs.msg")),
        ("MUJOCO_GL", os.environ.get("MUJOCO_GL", "(unset; the project uses egl)")),
        (
            "ROS_AUTOMATIC_DISCOVERY_RANGE",
            os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "(unset: set LOCALHOST unless you mean to leave loopback)"),
        ),
        ("ROS_DOMAIN_ID", os.environ.get("ROS_DOMAIN_ID", "(unset: 0)")),
    ]
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    return 0
