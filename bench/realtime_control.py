"""Does training stall the realtime control loop? The sim_realtime graph, with the learner's two trainers.

    MUJOCO_GL=egl nice -n 5 .venv/bin/python bench/realtime_control.py --rate 10 --utd 4 --episodes 3

Runs ``launch_scripts/graphs/sim_realtime.yaml`` (sim_franka in realtime mode, RealSense-format camera
topics, the whole node graph) three times in the same run, with RLPD at its real size (10 critics
256×256, batch 256) and ``--utd`` critic updates per learner step:

- ``thread``: the learner's default, learner steps on a thread of their own, one granted per action;
- ``budget``: in the control tick, a learner step only when its measured cost fits in
  ``train_budget`` (0.6) of the control period that is left after acting;
- ``no budget`` (``trainer: budget, train_budget: 0``, the baseline): a learner step in every control
  tick, however long it takes — what a single-threaded loop without a budget does.

From the learner's episodes.csv it reports, over all episodes: control ticks, ticks that came more
than 1.5 periods after the previous one (``late``), the longest tick interval, learner steps taken and
skipped, the mean learner-step time, and the frames the learner dropped (no new frame on a tick) or
skipped (frames between two actions). The machine is shared: compare the two rows of one run.
Writes ``bench/results/realtime_control.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flora.eval.results import write_json  # noqa: E402
from launch_scripts.environment import FASTDDS_PROFILE, claim_domain_id  # noqa: E402

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)

from tests.e2e.graphs import episodes, realtime_overrides, start_graph  # noqa: E402

COLUMNS = ("steps", "ticks_late", "updates", "updates_skipped", "frames_dropped", "frames_skipped")


def run(label: str, trainer: str, budget: float, args: argparse.Namespace, work: Path) -> dict:
    tmp = work / label.replace(" ", "_")
    tmp.mkdir()
    steps = args.episodes * args.steps
    overrides = realtime_overrides(tmp, max_episode_steps=args.steps, max_env_steps=steps,
                                   control_rate_hz=args.rate, trainer=trainer, train_budget=budget, **{
                                       "rl.utd_ratio": args.utd, "rl.hidden_dims": [256, 256],
                                       "rl.batch_size": 256, "rl.learning_starts": 8})
    overrides["sim_franka"] = {"rate_hz": args.camera_rate}
    domain = claim_domain_id(os.getpid() + 7 * len(list(work.iterdir())))
    launcher = start_graph("sim_realtime.yaml", overrides, tmp / "logs", {"ROS_DOMAIN_ID": str(domain)})
    started = time.monotonic()
    try:
        failure = launcher.wait(timeout_s=args.timeout)
    finally:
        launcher.stop()
    if failure or not launcher.finished:
        raise SystemExit(f"{label}: the graph did not finish ({failure or 'timed out'}); logs in {tmp / 'logs'}")
    rows = episodes(tmp / "run")
    out = {c: sum(int(r[c]) for r in rows) for c in COLUMNS}
    out["tick_interval_max_ms"] = max(float(r["tick_interval_max_ms"]) for r in rows)
    timed = [r for r in rows if r["train_ms_mean"]]
    out["train_ms_mean"] = round(sum(float(r["train_ms_mean"]) * int(r["updates"]) for r in timed)
                                 / max(1, sum(int(r["updates"]) for r in timed)), 1)
    out["episodes"] = len(rows)
    out["wall_s"] = round(time.monotonic() - started, 1)
    return {"label": label, "trainer": trainer, "train_budget": budget, **out}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=10.0, help="learner control rate, Hz")
    parser.add_argument("--camera-rate", type=float, default=20.0, help="sim (camera) rate, Hz")
    parser.add_argument("--utd", type=int, default=4, help="critic updates per learner step")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20, help="transitions per episode (time limit)")
    parser.add_argument("--timeout", type=float, default=400.0, help="seconds per graph run")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "realtime_control.json"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="flora_realtime_bench_") as work:
        results = [run(label, trainer, budget, args, Path(work)) for label, trainer, budget in
                   (("thread", "thread", 0.6), ("budget", "budget", 0.6), ("no budget", "budget", 0.0))]
    period_ms = 1000.0 / args.rate
    print(f"\nrealtime control at {args.rate:g} Hz (period {period_ms:.0f} ms), camera {args.camera_rate:g} Hz, "
          f"RLPD 10×256² critics, batch 256, UTD {args.utd}")
    header = f"{'':10} {'ticks':>6} {'late':>5} {'max ms':>7} {'updates':>8} {'skipped':>8} {'step ms':>8} " \
             f"{'dropped':>8} {'frames skipped':>15}"
    print(header)
    for r in results:
        print(f"{r['label']:10} {r['steps']:>6} {r['ticks_late']:>5} {r['tick_interval_max_ms']:>7.0f} "
              f"{r['updates']:>8} {r['updates_skipped']:>8} {r['train_ms_mean']:>8.1f} {r['frames_dropped']:>8} "
              f"{r['frames_skipped']:>15}")
    write_json(args.out, {"args": vars(args), "results": results}, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
