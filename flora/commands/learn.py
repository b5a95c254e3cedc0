"""``flora learn``: learn a symbolic reward from a few demonstration bags (paper section V).

Bags → motion flow (the ``/flora/flow`` topic when the bag has it, else the Flow-Generator on the
camera topics with ``--roi-spec``) → per-step stage labels → 60/40 train/validation split by
trajectory → Algorithm 1: the proposer's programs, θ tuned by GP-UCB on the training split, the
best by J on all demos kept → a reward artifact (YAML) and a report PNG (and, with ``--rerun``, a
rerun recording of every demo: frames, tracked points, potential, stage, milestone, shaped reward,
labels and the sim's truth; :mod:`flora.learning.recording`). A bag that cannot be used is
skipped with a warning naming it; fewer than ``--min-demos`` usable bags is an error.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    from flora.learning.config import LearnConfig

    parser = subparsers.add_parser("learn", help="learn a reward artifact from demonstration bags",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bags", nargs="+", required=True, type=Path, help="demonstration bags (MCAP), about five")
    parser.add_argument("--task-spec", required=True,
                        help="task spec YAML (task, description, rois, subtasks), or the name of a built-in one "
                        "(box_open, peg_insert, bulb_unscrew)")
    parser.add_argument("--out", required=True, type=Path, help="where to write the reward artifact (YAML)")
    parser.add_argument("--roi-spec", type=Path, default=None,
                        help="RoI spec for bags without a /flora/flow topic (flora roi from-sim / flora roi make)")
    parser.add_argument("--report", type=Path, default=None,
                        help="report PNG (default: the artifact's path with .png); 'none' to skip")
    parser.add_argument("--rerun", type=Path, default=None, metavar="PATH.rrd",
                        help="also write a rerun recording of every demo scored by the learned reward "
                        "(open it with `rerun PATH.rrd`)")
    parser.add_argument("--rerun-no-frames", action="store_true",
                        help="leave the colour frames out of the rerun recording (a smaller file)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    # Every LearnConfig field is an option, with its documented default: one definition of each.
    for f in dataclasses.fields(LearnConfig):
        flag = "--" + f.name.replace("_", "-")
        kwargs: dict = {"default": f.default, "help": f"{f.metadata.get('help', '')} (default: {f.default})"}
        if f.type in (int, "int"):
            kwargs["type"] = int
        elif f.type in (float, "float"):
            kwargs["type"] = float
        if f.name == "proposer":
            kwargs["choices"] = ("symbolic", "llm")
        parser.add_argument(flag, **kwargs)
    parser.set_defaults(run=run)


def _load_spec(value: str):
    from flora.learning.task_spec import TaskSpec

    path = Path(value)
    if path.is_file():
        return TaskSpec.load(path)
    if path.suffix in (".yaml", ".yml") or "/" in value:
        return TaskSpec.load(path)  # names the missing file
    return TaskSpec.builtin(value)


def run(args: argparse.Namespace) -> int:
    import torch

    from flora.learning.config import LearnConfig
    from flora.learning.dataset import DatasetError
    from flora.learning.labels import LabelError
    from flora.learning.pipeline import learn
    from flora.learning.report import write_report
    from flora.learning.search import SearchError
    from flora.learning.task_spec import TaskSpecError

    # BO's GP fits are small: more threads only contend with the other processes on a shared machine.
    torch.set_num_threads(1)
    config = LearnConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(LearnConfig)})

    def log(msg: str) -> None:
        print(msg, file=sys.stderr if msg.startswith("warning") else sys.stdout, flush=True)

    try:
        spec = _load_spec(args.task_spec)
        roi_spec = None
        if args.roi_spec is not None:
            from flora.flow.roi import RoiSpec, RoiSpecError

            try:
                roi_spec = RoiSpec.load(args.roi_spec)
            except RoiSpecError as exc:
                print(f"flora learn: {exc}", file=sys.stderr)
                return 2
        result = learn(args.bags, spec, config, roi_spec=roi_spec,
                       roi_spec_path=str(args.roi_spec) if args.roi_spec else None, progress=not args.quiet, log=log)
    except (DatasetError, LabelError, TaskSpecError, SearchError, ValueError) as exc:
        print(f"flora learn: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    result.artifact.save(args.out)
    scores = result.artifact.scores
    print(f"best program {result.artifact.program.name}: {result.artifact.program.description}")
    print(f"J per demo: train {scores['train']['J_mean']:.3f}, validation {scores['val']['J_mean']:.3f}, "
          f"all demos {scores['demo']['J_mean']:.3f} (of at most 3: C_stage + C_prog + C_pbrs)")
    print(f"wrote {args.out}")
    report = args.report if args.report is not None else args.out.with_suffix(".png")
    if str(report).lower() != "none":
        write_report(report, result.artifact, spec, result.demos, result.labels, result.roles, result.search)
        print(f"wrote {report}")
    if args.rerun is not None:
        from flora.learning.recording import DemoRecording
        from flora.reward import score_episode

        with DemoRecording(args.rerun, frames=not args.rerun_no_frames, application_id="flora_learn") as rec:
            for demo, labels in zip(result.demos, result.labels, strict=True):
                rec.add(demo, score_episode(result.artifact, list(demo.flows), list(demo.successes)), labels)
        print(f"wrote {args.rerun} ({len(result.demos)} demos, {rec.frames_logged} colour frames)")
    t = result.timings
    print(f"learning took {result.seconds:.0f} s (flows {t['flows_s']:.0f} s, labels {t['labels_s']:.1f} s, "
          f"search {t['search_s']:.0f} s; {len(result.search.history)} candidates)")
    return 0
