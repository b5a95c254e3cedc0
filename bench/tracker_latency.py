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
all frames.

End to end (``--e2e-frames``, 0 to skip): the same episode, played back and forth so the motion
stays continuous, is written to an MCAP bag at 30 Hz and replayed in real time by the real
``bag_player`` process into real ``camera`` → ``roi`` → ``tracker`` (``roi_source: topic``)
processes over DDS. The latency of a frame is from the moment its last part (camera_info, sent
after colour and depth) reaches a subscriber in this process to the moment its FlowState does —
what the camera, roi and tracker hops add on top of the driver's own transport; "dropped" counts
played frames without a FlowState. The first frame waits for relocation and the generator's start
(0.5-1 s here) and the frames behind it queue; "steady" is from the first frame back within one
camera period (the backlog drained; ``backlog_frames`` says when), and ``latency_ms`` has every
frame. The in-process ``generator`` rows are the baseline.

The target (issue): p99 <= 10 ms at 640x480 with 128 points. The machine has 2 cores
shared with other jobs; OpenCV's thread count is printed and can be set with ``--cv-threads``.

Run: ``MUJOCO_GL=egl python bench/tracker_latency.py --out bench/results/tracker_latency.json``
(``--points 128 --repeats 3 --e2e-frames 300`` for a shorter run).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np

from flora.eval.results import write_json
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


E2E_HZ = 30.0


def write_replay_bag(path: Path, frames: list[RgbdFrame], k: CameraIntrinsics, n_frames: int) -> list[int]:
    """``n_frames`` frames at 30 Hz (the episode forwards, backwards, forwards, ...) with one START;
    returns the frame stamps."""
    from flora.bags import BagWriter
    from flora.robot.topics import CameraTopics, FloraTopics
    from flora_msgs_py import convert, sensors

    cam, flora = CameraTopics(), FloraTopics()
    cycle = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))
    step_ns, t0 = int(1e9 / E2E_HZ), 1_000_000_000
    stamps = []
    with BagWriter(path, compression="lz4") as bag:
        bag.write(flora.episode_event, "flora_msgs/msg/EpisodeEvent",
                  convert.episode_event_fields(convert.EPISODE_START, 1, t0, task=TASK), t0)
        for i in range(n_frames):
            f, stamp = frames[cycle[i % len(cycle)]], t0 + i * step_ns
            bag.write(cam.color, "sensor_msgs/msg/Image", sensors.rgb_image_fields(f.rgb, stamp, "camera"), stamp)
            bag.write(cam.depth, "sensor_msgs/msg/Image", sensors.depth_image_fields(f.depth, stamp, "camera"), stamp)
            bag.write(cam.camera_info, "sensor_msgs/msg/CameraInfo", sensors.camera_info_fields(k, stamp, "camera"),
                      stamp)
            stamps.append(stamp)
    return stamps


def end_to_end(label: str, frames: list[RgbdFrame], k: CameraIntrinsics, spec, n_frames: int,
               workdir: Path) -> dict[str, Any]:
    """Bag replay at 30 Hz → camera → roi → tracker as real processes; latency and dropped frames."""
    import rclpy
    from flora_msgs.msg import FlowState
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo

    from flora.robot.topics import CameraTopics, FloraTopics
    from flora_msgs_py import convert
    from launch_scripts.environment import FASTDDS_PROFILE, claim_domain_id
    from launch_scripts.launcher import Graph, GraphLauncher

    # This process is a participant too: loopback discovery and the large shared-memory segment.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)
    cam, flora = CameraTopics(), FloraTopics()
    spec_path = spec.save(workdir / f"{label}.roi.yaml")
    bag = workdir / f"{label}.mcap"
    stamps = write_replay_bag(bag, frames, k, n_frames)
    domain = claim_domain_id(os.getpid() + len(label))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("latency_probe", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    ready: dict[int, float] = {}
    flowed: dict[int, float] = {}
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(CameraInfo, cam.camera_info,
                             lambda m: ready.setdefault(convert.stamp_ns_of(m), time.monotonic()), qos)
    node.create_subscription(FlowState, flora.flow,
                             lambda m: flowed.setdefault(convert.stamp_ns_of(m), time.monotonic()), qos)
    pipeline = GraphLauncher(Graph.from_dict({"nodes": [
        {"name": "camera", "module": "flora_nodes.camera", "parameters": {"report_period_s": 1.0}},
        {"name": "roi", "module": "flora_nodes.roi", "parameters": {"roi_spec": str(spec_path)}},
        {"name": "tracker", "module": "flora_nodes.tracker",
         "parameters": {"roi_spec": str(spec_path), "roi_source": "topic"}},
    ]}), workdir / f"logs_{label}", domain_id=domain, echo=False)
    player = None
    try:
        pipeline.start()
        deadline = time.monotonic() + 120
        while not (node.count_subscribers(flora.rgbd) >= 2 and node.count_subscribers(flora.episode_event) >= 2
                   and node.count_subscribers(cam.camera_info) >= 2 and node.count_publishers(flora.flow) >= 1):
            if pipeline.poll() or time.monotonic() > deadline:
                raise RuntimeError(f"pipeline did not come up: {pipeline.failure or 'timeout'}")
            executor.spin_once(timeout_sec=0.05)
        player = GraphLauncher(Graph.from_dict({"nodes": [{
            "name": "bag_player", "module": "flora_nodes.bag_player", "main": True,
            "parameters": {"bag": str(bag), "rate": 1.0, "wait_for": [cam.color, cam.depth, cam.camera_info,
                                                                       flora.episode_event]}}]}),
            workdir / f"logs_{label}_player", domain_id=domain, echo=False)
        player.start()
        deadline = time.monotonic() + 120 + n_frames / E2E_HZ
        while not player.finished and time.monotonic() < deadline:
            if player.poll() or pipeline.poll():
                raise RuntimeError(player.failure or pipeline.failure)
            executor.spin_once(timeout_sec=0.01)
        settle = time.monotonic() + 10.0  # let the last frames through
        while len(flowed) < len(stamps) and time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.01)
        time.sleep(1.5)  # one more camera report
    finally:
        if player is not None:
            player.stop()
        pipeline.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        bag.unlink(missing_ok=True)  # hundreds of MB at 640x480
    # Where frames were lost: the camera's own count of frames it forwarded (its last report).
    import re

    reports = re.findall(r"frames: (\d+) forwarded", (workdir / f"logs_{label}" / "camera.log").read_text())
    per_frame = [flowed[s] - ready[s] if s in flowed and s in ready else None for s in stamps]
    latency = [dt for dt in per_frame if dt is not None]
    row: dict[str, Any] = {"resolution": label, "stage": "e2e bag→camera→roi→tracker", "frames": len(stamps),
                           "frames_seen": sum(s in ready for s in stamps),
                           "camera_forwarded": int(reports[-1]) if reports else None,
                           "dropped": sum(s not in flowed for s in stamps), "rate_hz": E2E_HZ}
    if latency:
        row.update(stats(latency))
    # The episode's first frame costs a relocation and a start (0.5-1 s): the frames behind it queue,
    # and the backlog drains at what the pipeline is faster than the camera. It has drained at the first
    # frame whose FlowState came within one camera period; the steady state is from there on.
    drained = next((i for i, dt in enumerate(per_frame) if i > 0 and dt is not None and dt <= 1.0 / E2E_HZ), None)
    row["first_frame_ms"] = None if per_frame[0] is None else 1000.0 * per_frame[0]
    row["backlog_frames"] = drained  # None: the backlog never drained
    if drained is not None:
        row["steady"] = stats([dt for dt in per_frame[drained:] if dt is not None])
    row["latency_ms"] = [None if dt is None else round(1000.0 * dt, 1) for dt in per_frame]
    row["dropped_at"] = _ranges([i for i, s in enumerate(stamps) if s not in flowed])
    return row


def _ranges(indices: list[int]) -> list[list[int]]:
    """[0, 1, 2, 7] → [[0, 2], [7, 7]]."""
    out: list[list[int]] = []
    for i in indices:
        if out and i == out[-1][1] + 1:
            out[-1][1] = i
        else:
            out.append([i, i])
    return out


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
    parser.add_argument("--e2e-frames", type=int, default=300,
                        help="frames of the end-to-end run through real node processes at 30 Hz (0: skip)")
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
        if args.e2e_frames > 0:
            import tempfile

            with tempfile.TemporaryDirectory(prefix="flora_e2e_") as tmp:
                row = end_to_end(label, frames, k, spec, args.e2e_frames, Path(tmp))
            results.setdefault("e2e", []).append(row)
            print(f"{label:<10}{'':>7}  {'e2e':<12}{row.get('p50_ms', float('nan')):>8.2f}"
                  f"{row.get('p99_ms', float('nan')):>8.2f}{row.get('max_ms', float('nan')):>8.2f}{row['frames']:>8}"
                  f"  camera→roi→tracker processes at {E2E_HZ:g} Hz: {row['dropped']} of {row['frames']} frames "
                  f"without a FlowState (frame ranges {row['dropped_at']}; the camera forwarded "
                  f"{row['camera_forwarded']})")
            first = "?" if row["first_frame_ms"] is None else f"{row['first_frame_ms']:.0f} ms"
            if "steady" in row:
                st = row["steady"]
                print(f"{label:<10}{'':>7}  {'e2e steady':<12}{st['p50_ms']:>8.2f}{st['p99_ms']:>8.2f}"
                      f"{st['max_ms']:>8.2f}{st['n']:>8}  from frame {row['backlog_frames']}, where the backlog "
                      f"behind the first frame ({first}: relocation and start) had drained")
            else:
                print(f"{label:<10}{'':>7}  {'e2e steady':<12}  the backlog behind the first frame "
                      f"({first}) never drained: the pipeline is slower than the camera here")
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
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
