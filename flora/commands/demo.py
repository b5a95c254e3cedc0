"""``flora demo``: the main job on the simulated arm — demos, reward learning, RLPD, a report.

1. record scripted demonstrations of the task to MCAP (``flora sim record``);
2. make the task's RoI spec from the sim's reference frame (``flora roi from-sim``);
3. learn the reward offline from the demos (``flora learn``, symbolic proposer, no LLM);
4. launch the node graph in lockstep against the sim (``launch_scripts/graphs/sim_lockstep.yaml``)
   and train RLPD on the learned reward until ``--env-steps`` or ``--minutes``;
5. print a success-rate table and write a plot of success and return against env steps and
   wall-clock time, plus the reward curves of the last rollouts.

Everything lands in one run directory, printed at the start and the end.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

GRAPH = Path(__file__).resolve().parents[2] / "launch_scripts" / "graphs" / "sim_lockstep.yaml"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo", help="run the main job on the simulated arm (demos → reward → RLPD → report)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--task", default="box_open", help="simulated task (default: box_open)")
    parser.add_argument("--demos", type=int, default=5, help="scripted demonstrations to record (default: 5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first demonstration (default: 0)")
    parser.add_argument("--env-steps", type=int, default=12000, help="RLPD training budget in env steps")
    parser.add_argument("--minutes", type=float, default=None, help="bound on RLPD training wall-clock time")
    parser.add_argument("--quick", action="store_true", help="a first look that finishes within 5 minutes")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default: runs/demo-<time>)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from flora.cli import main as flora
    from flora.rl.report import invalid_count, plot_run, read_csv, success_table
    from launch_scripts.launcher import Graph, GraphLauncher

    run_dir = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    run_dir.mkdir(parents=True, exist_ok=True)
    env_steps, minutes = args.env_steps, args.minutes
    learn_options: list[str] = []
    if args.quick:
        env_steps, minutes = min(env_steps, 600), min(minutes or 2.0, 2.0)
        learn_options = ["--iterations", "2", "--candidates", "4", "--bo-budget", "8"]
    print(f"flora demo: task {args.task}, run directory {run_dir}", flush=True)
    started = time.monotonic()

    print("[1/5] recording scripted demonstrations", flush=True)
    demos = run_dir / "demos"
    if flora(["sim", "record", "--task", args.task, "--episodes", str(args.demos), "--seed", str(args.seed),
              "--out", str(demos)]) != 0:
        return 1
    print("[2/5] RoI spec from the sim's reference frame", flush=True)
    roi_spec = run_dir / f"{args.task}.roi.yaml"
    if flora(["roi", "from-sim", "--task", args.task, "--out", str(roi_spec)]) != 0:
        return 1
    print("[3/5] learning the reward offline (symbolic proposer)", flush=True)
    artifact = run_dir / "reward.yaml"
    if flora(["learn", "--bags", *map(str, sorted(demos.glob("*.mcap"))), "--task-spec", args.task,
              "--roi-spec", str(roi_spec), "--out", str(artifact), "--seed", str(args.seed), *learn_options]) != 0:
        return 1

    print(f"[4/5] RLPD on the node graph, lockstep: up to {env_steps} env steps"
          + (f" or {minutes:g} minutes" if minutes else ""), flush=True)
    from flora.artifact import RewardArtifact

    rois = list(RewardArtifact.load(artifact).roi_spec["names"])
    learner_dir = run_dir / "learner"
    overrides = {
        "sim_franka": {"task": args.task},
        "roi": {"roi_spec": str(roi_spec)},
        "tracker": {"roi_spec": str(roi_spec)},
        "potential": {"artifact": str(artifact)},
        "reward": {"artifact": str(artifact)},
        "learner": {"task": args.task, "run_dir": str(learner_dir), "max_env_steps": env_steps, "roi_names": rois,
                    "rotation": args.task == "bulb_unscrew", "demo_dir": str(demos), "artifact": str(artifact),
                    "roi_spec": str(roi_spec)},
    }
    launcher = GraphLauncher(Graph.load(GRAPH, overrides), run_dir / "logs", echo=False)
    try:
        launcher.start()
        failure = launcher.wait(timeout_s=None if minutes is None else minutes * 60)
    except KeyboardInterrupt:
        failure = None
        print("interrupted: stopping the graph (the learner saves a checkpoint)")
    finally:
        launcher.stop()
    if failure:
        print(f"the graph stopped: {failure}")
        return 1

    print("[5/5] report", flush=True)
    episodes_csv = learner_dir / "episodes.csv"
    if not episodes_csv.exists():
        print(f"no episode finished; see the node logs in {run_dir / 'logs'}")
        return 1
    rows = read_csv(episodes_csv)
    print(f"{'env steps':>14}  {'episodes':>8}  {'success':>9}  {'mean return':>11}")
    for span, n, successes, mean_return in success_table(rows):
        print(f"{span:>14}  {n:>8}  {successes:>4}/{n:<4}  {mean_return:>11.3f}")
    if invalid := invalid_count(rows):
        print(f"  ({invalid} invalid episode(s) left out: not trained on; reasons in {episodes_csv})")
    plot = plot_run(learner_dir, run_dir / "training.png", f"FLORA + RLPD on {args.task} (lockstep sim)")
    print(f"done in {(time.monotonic() - started) / 60:.1f} min; run directory {run_dir}")
    print(f"  reward artifact {artifact} (report {artifact.with_suffix('.png')})")
    print(f"  training plot   {plot}")
    print(f"  episodes        {episodes_csv}")
    return 0
