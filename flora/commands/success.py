"""``flora success``: a success classifier from demonstration bags (the sparse R on hardware).

``flora success train`` learns p(task done | colour frame) from the bags' frames and their recorded
``SuccessSignal`` (:mod:`flora.learning.success_classifier`) and prints how it does on them: the
frame at which it would first declare success in each demo against the recorded one. Run it live
with the ``success_classifier`` node, which feeds the ``success`` node's ``classifier`` source.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("success", help="train a success classifier on demonstration frames",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="success_command", required=True, metavar="SUCCESS_COMMAND")
    train = commands.add_parser(
        "train", help="learn p(success | frame) from demo bags",
        description="Positives: frames whose recorded success is true; negatives: frames more than "
        "--margin-steps before a demo's first success (the frames in between are left out).")
    train.add_argument("--bags", nargs="+", required=True, type=Path, help="demonstration bags (MCAP)")
    train.add_argument("--out", required=True, type=Path, help="classifier file to write (*.pt)")
    train.add_argument("--iterations", type=int, default=800, help="training batches (default 800)")
    train.add_argument("--margin-steps", type=int, default=5,
                       help="frames before a demo's first success left out of training (default 5)")
    train.add_argument("--size", type=int, default=64, help="input side in pixels (default 64)")
    train.add_argument("--threshold", type=float, default=0.5, help="score that counts as success (default 0.5)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(run=run_train)


def run_train(args: argparse.Namespace) -> int:
    from flora.learning.success_classifier import SuccessClassifierConfig, frames_from_bags, train_success_classifier

    try:
        config = SuccessClassifierConfig(size=args.size, margin_steps=args.margin_steps, iterations=args.iterations,
                                         threshold=args.threshold, seed=args.seed)
        data = frames_from_bags(args.bags, config.margin_steps)
        model = train_success_classifier(data, config, progress=not args.quiet)
    except ValueError as exc:
        print(f"flora success train: {exc}", file=sys.stderr)
        return 2
    path = model.save(args.out)
    r = model.report
    print(f"{r['positives']} positive / {r['negatives']} negative frames from {len(data.bags)} demos; "
          f"on them: positive recall {r['positive_recall']:.2f}, negative accuracy {r['negative_accuracy']:.2f}")
    print(f"{'demo':40s} {'frames':>6s} {'recorded':>8s} {'declared':>8s}")
    for d in r["demos"]:
        recorded = "-" if d["recorded_success"] is None else str(d["recorded_success"])
        declared = "never" if d["declared"] is None else str(d["declared"])
        print(f"{d['bag'][:40]:40s} {d['frames']:6d} {recorded:>8s} {declared:>8s}")
    print(f"wrote {path}")
    return 0
