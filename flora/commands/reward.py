"""``flora reward``: use a learned reward artifact on recorded episodes.

``flora reward score`` scores bags step by step exactly as the potential and reward nodes do online
(:func:`flora.reward.score_episode`: o_0 is the bag's first flow frame, PBRS-MS with the artifact's
γ, K, φ_max and bonuses, the episode ending at the first success) and writes one CSV row per step;
with ``--rerun PATH.rrd`` also a rerun recording of every bag (:mod:`flora.learning.recording`).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import sys
from pathlib import Path

CSV_COLUMNS = ("bag", "step", "stamp_ns", "potential", "stage", "milestone", "reward", "local_pbrs", "global_ms",
               "env_reward", "success", "valid", "error")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("reward", help="score recorded episodes with a reward artifact",
                                   description=__doc__)
    commands = parser.add_subparsers(dest="reward_command", required=True, metavar="REWARD_COMMAND")
    score = commands.add_parser(
        "score", help="per-step potential, stage, milestone and shaped reward of bags, as CSV",
        description="Score each bag with the artifact (the same evaluation the nodes run online) and write one "
        f"CSV row per step with the columns {', '.join(CSV_COLUMNS)}. A bag that cannot be read is reported "
        "and skipped; the exit code is 1 when none could be scored.",
    )
    score.add_argument("--artifact", required=True, type=Path, help="reward artifact YAML (from flora learn)")
    score.add_argument("--bags", nargs="+", required=True, type=Path, help="bags to score")
    score.add_argument("--csv", required=True, type=Path, help="output CSV")
    score.add_argument("--roi-spec", type=Path, default=None,
                       help="RoI spec for bags without a /flora/flow topic (the Flow-Generator runs on the camera)")
    score.add_argument("--confirm-success", action="store_true",
                       help="count a recorded success only on a frame the program puts in its last stage, as the "
                       "reward node does with confirm_success (the episode goes on past a refused one)")
    score.add_argument("--rerun", type=Path, default=None, metavar="PATH.rrd",
                       help="also write a rerun recording: per bag, frames, tracked points, potential, stage, "
                       "milestone, shaped reward (and the sim's truth when recorded)")
    score.add_argument("--rerun-no-frames", action="store_true",
                       help="leave the colour frames out of the rerun recording (a smaller file)")
    score.set_defaults(run=run_score)


def run_score(args: argparse.Namespace) -> int:
    from flora.artifact import ArtifactError, RewardArtifact
    from flora.learning.dataset import DatasetError, load_demo
    from flora.learning.task_spec import Subtask, TaskSpec
    from flora.reward import score_episode

    try:
        artifact = RewardArtifact.load(args.artifact)
    except ArtifactError as exc:
        print(f"flora reward score: {exc}", file=sys.stderr)
        return 2
    roi_spec = None
    if args.roi_spec is not None:
        from flora.flow.roi import RoiSpec, RoiSpecError

        try:
            roi_spec = RoiSpec.load(args.roi_spec)
        except RoiSpecError as exc:
            print(f"flora reward score: {exc}", file=sys.stderr)
            return 2
    # Only the RoIs matter for reading the bags: the flow must provide the ones the artifact expects.
    spec = TaskSpec(task=str(artifact.roi_spec.get("task", "")), description="",
                    rois=tuple(artifact.roi_spec["names"]), subtasks=(Subtask("any"),))
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    scored = failed = 0
    recording = None
    if args.rerun is not None:
        from flora.learning.recording import DemoRecording

        recording = DemoRecording(args.rerun, frames=not args.rerun_no_frames, application_id="flora_reward_score")
    with args.csv.open("w", newline="") as f, recording if recording is not None else contextlib.nullcontext():
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for bag in args.bags:
            try:
                demo = load_demo(bag, spec, roi_spec)
            except DatasetError as exc:
                print(f"warning: skipping {bag}: {exc}", file=sys.stderr)
                failed += 1
                continue
            rows = score_episode(artifact, list(demo.flows), list(demo.successes),
                                 confirm_success=args.confirm_success)
            for r in rows:
                writer.writerow((demo.name, r.step, int(demo.stamps_ns[r.step]), f"{r.potential:.6g}", r.stage,
                                 r.milestone, f"{r.reward:.6g}", f"{r.local:.6g}", f"{r.global_:.6g}",
                                 f"{r.env_reward:.6g}", int(bool(demo.successes[r.step])), int(r.valid), r.error))
            if recording is not None:
                recording.add(demo, rows)
            ret = sum(r.reward for r in rows)
            invalid = sum(not r.valid for r in rows)
            print(f"{demo.name}: {len(rows)} steps, final potential {rows[-1].potential:.3f}, max "
                  f"{max(r.potential for r in rows):.3f}, milestone {rows[-1].milestone}/{artifact.num_milestones}, "
                  f"return {ret:.3f}{f', {invalid} invalid steps' if invalid else ''}")
            scored += 1
    print(f"wrote {args.csv} ({scored} bag(s) scored{f', {failed} skipped' if failed else ''})")
    if recording is not None:
        print(f"wrote {args.rerun} ({scored} bag(s), {recording.frames_logged} colour frames)")
    return 0 if scored else 1
