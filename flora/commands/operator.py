"""``flora operator ACTION``: the operator's signals to a running graph, for PCs without the ``ros2`` CLI.

  success   std_msgs/Bool true on /flora/operator/success (the success node's operator_topic source)
  ready     std_msgs/Bool true on /flora/operator/ready (objects reset: the learner's hardware reset goes on)
  estop     std_msgs/Bool true on /flora/estop (the bridge latches a hold)
  release   std_msgs/Bool false on /flora/estop (the latch stays until `clear`)
  clear     /flora/estop/clear (refused while the e-stop still reads true)
  home      /flora/bridge/go_home (the arm returns to its home pose through the safety filter)
  status    print the bridge's status (JSON)
"""

from __future__ import annotations

import argparse
import os

ACTIONS = ("success", "ready", "estop", "release", "clear", "home", "status")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("operator", help="operator signals: success, ready, e-stop, go home, status",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=ACTIONS)
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for a service's answer")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    # Loopback unless the shell says otherwise, like every node `flora launch` starts (NOTES.md).
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from flora.robot.topics import FloraTopics
    from flora_nodes import operator

    t = FloraTopics()
    if args.action == "status":
        status = operator.read_status(t.bridge_status)
        print(status if status is not None else f"no status on {t.bridge_status} (is the bridge running?)")
        return 0 if status is not None else 1
    if args.action in ("clear", "home"):
        ok, message = operator.call_trigger(t.estop_clear if args.action == "clear" else t.go_home, args.timeout)
    else:
        topic, value = {"success": (t.operator_success, True), "ready": ("/flora/operator/ready", True),
                        "estop": (t.estop, True), "release": (t.estop, False)}[args.action]
        ok, message = operator.publish_bool(topic, value)
    print(message)
    return 0 if ok else 1
