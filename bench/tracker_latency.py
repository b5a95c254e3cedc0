"""Per-frame cost of tracking + lifting, at 224x224 and 640x480, for 64 / 128 / 256 points.

Frames are a real scripted ``box_open`` episode rendered once at each resolution and kept in
memory; the clock covers only the flow code. Rows, per resolution and point count:

* ``lift only`` — depth lookup + pinhole lifting of the points (the floor under any tracker);
* ``LK, no FB`` — pyramidal LK forward only, plus lifting (the baseline);
* ``LK + FB`` — the default tracker: LK forward and backward with the forward-backward check,
  plus lifting (``LKTracker.step``);
* ``generator`` — a whole ``FlowGenerator.step`` (tracking, gates, re-seeding, canonical frame,
  the MotionFlow), with ``points_per_roi`` chosen to give about that many points.

Each sequence is replayed ``--repeats`` times (the tracker restarted each time); p50/p99 are over
all frames. The target (issue): p99 <= 10 ms at 640x480 with 128 points. The machine has 2 cores
shared with other jobs; OpenCV's thread count is printed and can be set with ``--cv-threads``.

Run: ``MUJOCO_GL=egl python bench/tracker_latency.py --out bench/results/tracker_latency.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np

from flora.flow.camera import CameraIntrinsics, clean_depth, lift, lift_image, sample_depth
from flora.flow.canonical import fit_plane
from flora.flow.generator import FlowConfig, FlowGenerator
from flora.flow.sim_support import reference_spec_from_sim
from flora.flow.tracker import LKConfig, LKTracker, RgbdFrame

RESOLUTIONS = {"224x224": (224, 224), "640x480": (480, 640)}
TASK = "box_open"
STEP_NS = 100_000_000


def render_episode(size: tuple[int, int], seed: int) -> tuple[list[RgbdFrame], CameraIntrinsics]:
    from flora.sim import make_env
    from flora.sim.scripted import make_policy

    env = make_env(TASK, "default", image_size=size)
    try:
        policy = make_policy("scripted", env, seed=seed)
        obs, info = env.reset(seed=seed)
        k = CameraIntrinsics.from_any(env.camera_intrinsics())
        frames = []
        step = 0
        while True:
            frames.append(RgbdFrame(obs["rgb"].copy(), clean_depth(obs["depth"], 0.1, 4.0), step * STEP_NS))
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
            step += 1
            if terminated or truncated:
                break
    finally:
        env.close()
    return frames, k


def query_points(frame: RgbdFrame, k: CameraIntrinsics, n: int) -> np.ndarray:
    """``n`` trackable pixels above the table (corners, as the generator seeds them)."""
    points, _ = lift_image(frame.depth, k, stride=4)
    plane = fit_plane(points, 0.008)
    vs, us = np.mgrid[0 : k.height, 0 : k.width]
    xyz = lift(np.stack([us.ravel(), vs.ravel()], axis=1).astype(float), frame.depth.ravel(), k)
    with np.errstate(invalid="ignore"):
        mask = (plane.height(xyz) > 0.006).reshape(frame.depth.shape)
    gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
    corners = cv2.goodFeaturesToTrack(
        gray, maxCorners=n, qualityLevel=0.001, minDistance=1, mask=mask.astype(np.uint8) * 255
    )
    uv = corners.reshape(-1, 2).astype(np.float64)
    if len(uv) < n:  # top up with random object pixels
        ys, xs = np.nonzero(mask)
        pick = np.random.default_rng(0).choice(len(xs), n - len(uv), replace=False)
        uv = np.vstack([uv, np.stack([xs[pick], ys[pick]], axis=1)])
    return uv[:n]


def time_tracker(
    frames: list[RgbdFrame], k: CameraIntrinsics, uv0: np.ndarray, config: LKConfig, repeats: int
) -> list[float]:
    samples = []
    for _ in range(repeats):
        tracker = LKTracker(config)
        tracker.start(frames[0], uv0, k)
        for frame in frames[1:]:
            t0 = time.perf_counter()
            tracker.step(frame)
            samples.append(time.perf_counter() - t0)
    return samples


def time_lift(frames: list[RgbdFrame], k: CameraIntrinsics, uv0: np.ndarray, repeats: int) -> list[float]:
    samples = []
    z_prev = sample_depth(frames[0].depth, uv0)
    for _ in range(repeats):
        for frame in frames[1:]:
            t0 = time.perf_counter()
            z = sample_depth(frame.depth, uv0, z_prev, 0.05)
            lift(uv0, z, k)
            samples.append(time.perf_counter() - t0)
    return samples


def time_generator(
    frames: list[RgbdFrame], k: CameraIntrinsics, spec, points_per_roi: int, repeats: int
) -> tuple[list[float], int]:
    samples = []
    n = 0
    for _ in range(repeats):
        gen = FlowGenerator(spec, FlowConfig(points_per_roi=points_per_roi))
        flow = gen.start(frames[0].rgb, frames[0].depth, k, frames[0].stamp_ns)
        n = len(flow.points)
        for frame in frames[1:]:
            t0 = time.perf_counter()
            gen.step(frame.rgb, frame.depth, frame.stamp_ns)
            samples.append(time.perf_counter() - t0)
    return samples, n


def stats(samples: list[float]) -> dict[str, float]:
    ms = 1000.0 * np.asarray(samples)
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "n": len(ms),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--points", nargs="+", type=int, default=[64, 128, 256])
    parser.add_argument("--repeats", type=int, default=10, help="replays of each episode per configuration")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cv-threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.cv_threads is not None:
        cv2.setNumThreads(args.cv_threads)
    results: dict[str, Any] = {
        "task": TASK,
        "cv_threads": cv2.getNumThreads(),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "opencv": cv2.__version__,
        "rows": [],
    }
    print(
        f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    print(f"{'resolution':<10}{'points':>7}  {'stage':<12}{'p50 ms':>8}{'p99 ms':>8}{'max ms':>8}{'frames':>8}")
    for label, size in RESOLUTIONS.items():
        frames, k = render_episode(size, args.seed)
        spec = reference_spec_from_sim(TASK, size, seed=0)
        n_rois = len(spec.names)
        for n in args.points:
            uv0 = query_points(frames[0], k, n)
            rows = [
                ("lift only", stats(time_lift(frames, k, uv0, args.repeats))),
                ("LK, no FB", stats(time_tracker(frames, k, uv0, LKConfig(forward_backward=False), args.repeats))),
                ("LK + FB", stats(time_tracker(frames, k, uv0, LKConfig(), args.repeats))),
            ]
            gen_samples, gen_n = time_generator(frames, k, spec, max(1, round(n / n_rois)), args.repeats)
            rows.append(("generator", {**stats(gen_samples), "points": gen_n}))
            for stage, row in rows:
                npts = row.get("points", len(uv0))
                print(
                    f"{label:<10}{npts:>7}  {stage:<12}{row['p50_ms']:>8.2f}{row['p99_ms']:>8.2f}"
                    f"{row['max_ms']:>8.2f}{row['n']:>8}"
                )
                results["rows"].append(
                    {"resolution": label, "points": int(npts), "requested_points": n, "stage": stage, **row}
                )
    target = [
        r
        for r in results["rows"]
        if r["resolution"] == "640x480" and r["requested_points"] == 128 and r["stage"] == "LK + FB"
    ]
    if target:
        ok = target[0]["p99_ms"] <= 10.0
        results["target_640x480_128_p99_le_10ms"] = ok
        print(
            f"target p99 <= 10 ms at 640x480 with 128 points (LK + FB + lifting): "
            f"{target[0]['p99_ms']:.2f} ms -> {'met' if ok else 'NOT met'}"
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
