"""Control steps per second of the sim tasks, with RGB-D rendering and physics only.

Each task runs its scripted policy (so the physics has the contacts of real episodes) for the
same number of control steps twice in this process: once rendering RGB + depth at the chosen
size each step, once physics only (the baseline). Only ``env.step`` is timed; resets are not.

    MUJOCO_GL=egl python bench/sim_speed.py --out bench/results/sim_speed.json
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Sequence

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless machines

import mujoco

from flora.eval.results import write_json
from flora.sim import TASKS, SimConfig, make_env
from flora.sim.scripted import make_policy

TARGET_STEPS_PER_S = 15.0  # with rendering, on the project's 2-core machines


def time_steps(task: str, steps: int, image_size: int, render: bool, seed: int = 0) -> float:
    """Control steps per second of ``env.step`` over ``steps`` steps of scripted episodes."""
    config = SimConfig(render_rgb=render, render_depth=render)
    env = make_env(task, image_size=image_size, config=config)
    policy = make_policy("scripted", env, seed=seed)
    obs, info = env.reset(seed=seed)
    for _ in range(3):  # warm-up: first render allocates buffers
        obs, _, _, _, info = env.step(policy.act(obs, info))
    elapsed = 0.0
    episode = seed
    for _ in range(steps):
        action = policy.act(obs, info)
        start = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        elapsed += time.perf_counter() - start
        if terminated or truncated:
            episode += 1
            obs, info = env.reset(seed=episode)
    env.close()
    return steps / elapsed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--steps", type=int, default=200, help="timed control steps per task and mode")
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args(argv)

    rows = []
    for task in args.tasks:
        rendered = time_steps(task, args.steps, args.image_size, render=True)
        physics = time_steps(task, args.steps, args.image_size, render=False)
        rows.append(
            {
                "task": task,
                "steps_per_s_rgbd": rendered,
                "steps_per_s_physics": physics,
                "physics_over_rgbd": physics / rendered,
                "render_ms_per_step": 1000.0 / rendered - 1000.0 / physics,
                "meets_target": rendered >= TARGET_STEPS_PER_S,
            }
        )

    print(
        f"control steps/s, {args.image_size}x{args.image_size} RGB-D vs physics only "
        f"({args.steps} steps each; target >= {TARGET_STEPS_PER_S:g}/s with rendering)"
    )
    print(f"{'task':<14}{'rgbd/s':>9}{'physics/s':>11}{'ratio':>8}{'render ms':>11}  target")
    for r in rows:
        print(
            f"{r['task']:<14}{r['steps_per_s_rgbd']:>9.1f}{r['steps_per_s_physics']:>11.1f}"
            f"{r['physics_over_rgbd']:>8.1f}{r['render_ms_per_step']:>11.1f}  "
            f"{'ok' if r['meets_target'] else 'MISSED'}"
        )
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        result = {
            "image_size": args.image_size,
            "steps": args.steps,
            "target_steps_per_s": TARGET_STEPS_PER_S,
            "mujoco": mujoco.__version__,
            "gl": os.environ.get("MUJOCO_GL"),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "rows": rows,
        }
        write_json(args.out, result, indent=2)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
