"""``flora sim``: the simulated Franka tasks — record episodes to MCAP bags."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("sim", help="simulated Franka tasks: record demonstrations to MCAP bags",
                                   description=__doc__)
    sim_commands = parser.add_subparsers(dest="sim_command", required=True, metavar="SIM_COMMAND")
    record = sim_commands.add_parser(
        "record", help="record episodes (one MCAP bag each)",
        description="Run a policy in a simulated task and write one rosbag2-compatible MCAP bag per episode: "
        "RealSense-style camera topics, joint states, EE pose, actions, success, episode events and, "
        "under /sim/ground_truth/, the privileged state (for benchmarks and oracles only).",
    )
    record.add_argument("--task", required=True, help="box_open, peg_insert or bulb_unscrew")
    record.add_argument("--variant", default="default", help="default, position1, position2, view1, object1, object2")
    record.add_argument("--episodes", type=int, default=5, help="number of episodes (default 5)")
    record.add_argument("--seed", type=int, default=0, help="seed of the first episode; then seed+1, … (default 0)")
    record.add_argument("--out", type=Path, required=True, help="directory for the bags")
    record.add_argument("--policy", default="scripted", choices=("scripted", "noisy", "random"),
                        help="scripted demonstrator, noisy partial-success (D_PS), or random (D_random)")
    record.add_argument("--noise", type=float, default=0.0, help="extra action noise for scripted/noisy policies")
    record.add_argument("--image-size", type=int, default=224, help="camera image side in pixels (default 224)")
    record.set_defaults(run=run_record)


def run_record(args: argparse.Namespace) -> int:
    from flora.sim.record import record_episodes

    try:
        summary = record_episodes(task=args.task, variant=args.variant, episodes=args.episodes, seed=args.seed,
                                  out_dir=args.out, policy=args.policy, image_size=args.image_size,
                                  noise=args.noise)
    except ValueError as exc:  # unknown task/variant/policy: the message names it
        print(f"flora sim record: {exc}")
        return 2
    print(f"{summary.successes}/{summary.episodes} episodes succeeded; bags in {args.out}:")
    for bag, steps in zip(summary.bags, summary.steps, strict=True):
        print(f"  {bag.name}  ({steps} steps)")
    return 0
