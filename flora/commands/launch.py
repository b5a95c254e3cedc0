"""``flora launch GRAPH.yaml``: run a node graph (loopback only, private domain) until Ctrl-C or a node dies."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import yaml


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("launch", help="start, supervise and stop a node graph from a YAML file",
                                   description=__doc__)
    parser.add_argument("graph", type=Path, help="graph file (see launch_scripts/launcher.py for the format)")
    parser.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: a private one)")
    parser.add_argument("--log-dir", type=Path, default=None, help="node logs (default: runs/launch-<time>)")
    parser.add_argument("--timeout", type=float, default=None, help="stop the graph after this many seconds")
    parser.add_argument("--robot", type=Path, default=None, metavar="SETUP.yaml",
                        help="robot config (config/robots/*.yaml): its topics, limits, … set the graph's parameters")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a node parameter (value parsed as YAML); repeatable")
    parser.set_defaults(run=run)


def parse_overrides(items: list[str]) -> dict[str, dict]:
    overrides: dict[str, dict] = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not node or not param:
            raise SystemExit(f"--set expects NODE.PARAM=VALUE, got {item!r}")
        overrides.setdefault(node, {})[param] = yaml.safe_load(value)
    return overrides


def run(args: argparse.Namespace) -> int:
    from launch_scripts.launcher import GraphError, run_graph

    log_dir = args.log_dir or Path("runs") / time.strftime("launch-%Y%m%d-%H%M%S")
    try:
        return run_graph(args.graph, log_dir, args.domain, parse_overrides(args.overrides), args.timeout,
                         args.robot)
    except GraphError as exc:
        print(f"flora launch: {exc}")
        return 2
