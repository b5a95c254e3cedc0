"""The ``flora`` command: one CLI, one subcommand per job, ``--help`` on each.

Each subcommand lives in its own module under ``flora.commands`` and exposes
``register(subparsers)``, which adds its parser and sets ``run`` to the function that does the
work. Heavy imports happen inside ``run`` so ``flora --help`` stays instant.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

COMMAND_MODULES = (
    "flora.commands.bench",
    "flora.commands.demo",
    "flora.commands.doctor",
    "flora.commands.flow",
    "flora.commands.info",
    "flora.commands.launch",
    "flora.commands.learn",
    "flora.commands.operator",
    "flora.commands.program",
    "flora.commands.reward",
    "flora.commands.roi",
    "flora.commands.sim",
    "flora.commands.success",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flora",
        description="FLORA-ROS: learn an invariant symbolic reward from a few RGB-D demonstrations "
        "and train a Franka with RLPD on it.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Headless by default: MuJoCo picks its OpenGL back end when it first renders.
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
