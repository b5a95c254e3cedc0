"""Flow accuracy against the sim's ground truth, per task and variant (paper IV-A; issue acceptance).

For every task, variant and seed, the scripted policy runs one episode; the Flow-Generator sees
only the rendered RGB-D frames and the intrinsics. Measured:

* **Tracking error.** A point seeded at step s lies on some rigid body (the segmentation under its
  pixel says which); its true position at t is that body's motion from s to t applied to its
  lifted position at s. Per frame and RoI: the distance between the median of the RoI's visible
  tracked points and the median of the same points' true positions (camera frame; the canonical
  frame is rigid, so distances are the same there). Reported: median and p90 over frames.
* **Cross-variant invariance.** The canonical-frame RoI centroids of the same seed under
  ``position2`` and ``view1`` against ``default``, step by step (truncated to the shorter
  episode): median distance per RoI — of its median centroid, of its extent centre, of its carried
  centre (the flow's ``centres``: the middle of the t = 0 extent moved by the points' own motion) — and of the
  gripper's tool point (one physical point, so the faces a camera happens to sample do not move
  it). Also the gripper→object distance, a relative quantity that needs no frame, and each RoI's
  displacement o_t - o_0 of the median and of the carried centre (the motion since the first
  frame; the median's moves when the camera comes to see other faces of a body, the carried
  centre's should not). ``view1`` moves only the camera,
  so the scene — and with it the ideal canonical flow — is identical to ``default``; ``position2``
  moves the objects, so part of its difference is physical (the gripper starts elsewhere relative
  to them): the same comparison on the true positions of the tracked points ("ideal" columns)
  shows how much. The carried centre's ideal column is the ideal median's (a point carried by a
  multi-body RoI's motion has no defined truth); under ``view1``, where the scene is the same, its
  flow column alone is the error.
* **Turn.** Does the flow see a RoI turn about the table's normal? Per RoI, the twist about the
  canonical z of its points visible in two consecutive frames (not re-seeded between them), summed
  over the episode: of the tracked points and of the same points' true positions. A sum of
  frame-to-frame twists, not the twist since t = 0, so turns of more than half a revolution
  (bulb_unscrew: 1.25 turns) count whole; the sim's own count (the bulb's ``turned``) is beside it.
  Again over only the RoI's points that lie on its own bodies: there flow against ideal is what
  tracking makes of the body's own turn (bulb_unscrew: about a sixth of it, session 19).
* **Relocation.** With the task's default-variant spec (``flora roi from-sim``); when it fails
  (loudly, as designed) the episode is retried with a spec made from that variant's own
  reference frame, and failing that with ground-truth boxes (an oracle) so tracking is still
  measured; the table says which was used.

Run: ``MUJOCO_GL=egl python bench/flow_accuracy.py --out bench/results/flow_accuracy.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from flora.eval.results import write_json
from flora.flow.generator import FlowConfig, FlowGenerator, roi_summaries, summarize_points
from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import RelocationError
from flora.flow.sim_support import (
    GroundTruthRelocator,
    RigidPointTruth,
    SegmentationRenderer,
    reference_spec_from_sim,
    roi_geom_ids,
    task_rois,
    true_frame_anchors,
    world_frame,
)
from flora.potential.primitives import rotation_about_axis
from flora.sim import TASKS, VARIANTS, make_env
from flora.sim.scripted import make_policy

STEP_NS = 100_000_000  # 10 Hz control
FINGER_BODIES = ("panda0_leftfinger", "panda0_rightfinger")  # the gripper RoI's part that touches things


def fingertip_midpoint(env) -> np.ndarray:
    """World position halfway between the two fingertips (what the flow's tool point estimates)."""
    m, d = env.model, env.data
    return np.mean([d.site_xpos[m.site(f"{b}_tip").id] for b in FINGER_BODIES], axis=0)


def _pixels(geom_map: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h, w = geom_map.shape
    return geom_map[np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1), np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1)]


def run_episode(
    task: str, variant: str, seed: int, size: int, specs: dict[str, Any], config: FlowConfig, max_steps: int | None
) -> dict[str, Any]:
    """One scripted episode through the generator, with per-frame truth."""
    env = make_env(task, variant, size)
    seg = SegmentationRenderer(env)
    try:
        policy = make_policy("scripted", env, seed=seed)
        obs, info = env.reset(seed=seed)
        intr = env.camera_intrinsics()
        relocation: dict[str, Any] = {}
        gen = None
        for label in ("default", "variant", "ground_truth"):
            if label == "ground_truth":
                gen = FlowGenerator(specs["default"], config, relocator=GroundTruthRelocator(env, seg))
            else:
                if label == "variant" and variant == "default":
                    continue
                if label == "variant" and variant not in specs:
                    specs[variant] = reference_spec_from_sim(task, size, seed=0, variant=variant)
                gen = FlowGenerator(specs[label if label == "default" else variant], config)
            try:
                t0 = time.perf_counter()
                flow = gen.start(obs["rgb"], obs["depth"], intr, 0)
                relocation[label] = {
                    "ok": True,
                    "seconds": time.perf_counter() - t0,
                    "rois": {
                        n: {"method": loc.method, "confidence": round(loc.confidence, 3)} for n, loc in gen.rois.items()
                    },
                }
                relocation["used"] = label
                break
            except RelocationError as exc:
                relocation[label] = {"ok": False, "error": str(exc)}
        pose = env.camera_pose()
        rot, trans = pose[:3, :3], pose[:3, 3]
        names = flow.names
        roi_of = np.repeat(np.arange(len(names)), flow.counts)
        truth = RigidPointTruth(env.model, len(flow.points))
        truth.attach(
            np.arange(len(flow.points)),
            gen.point_camera_xyz @ rot.T + trans,
            _pixels(seg.render(env.data), gen.point_pixels),
            env.data,
        )
        tool = gen.tool_point_index
        if tool is not None:
            # The tool point stands for the fingertips' midpoint, which rides on the hand.
            hand = env.model.body("panda0_link7").id
            hand_geom = int(np.flatnonzero(env.model.geom_bodyid == hand)[0])
            truth.attach(np.array([tool]), fingertip_midpoint(env)[None], np.array([hand_geom]), env.data)
        frames: list[dict[str, Any]] = []
        step_seconds = []
        canonical = gen.canonical_frame
        # The frame the generator should have found, from the sim's bodies, and how far off it is.
        ideal = world_frame(*true_frame_anchors(env))
        est_pose = pose @ canonical.matrix()  # estimated canonical frame in the world
        cos_yaw = float(np.clip(est_pose[:3, 0] @ ideal[:3, 0], -1.0, 1.0))
        frame_error = {
            "origin_cm": 100 * float(np.linalg.norm(est_pose[:2, 3] - ideal[:2, 3])),
            "height_cm": 100 * float(est_pose[2, 3] - ideal[2, 3]),
            "yaw_deg": float(np.degrees(np.arccos(cos_yaw))),
            "tilt_deg": float(np.degrees(np.arccos(np.clip(est_pose[2, 2], -1.0, 1.0)))),
        }
        ideal_inv = np.linalg.inv(ideal)
        # Bodies each RoI is made of: a tracked point on any other body has left its RoI.
        definition = task_rois(task).rois
        roi_bodies = {n: set(env.model.geom_bodyid[roi_geom_ids(env.model, definition[n])].tolist()) for n in names}
        fingers = [env.model.body(b).id for b in FINGER_BODIES]
        gripper = roi_of == names.index("gripper")
        if tool is not None:
            gripper[tool] = False  # the finger share counts tracked points only

        previous: dict[str, Any] = {}

        def record(flow, reseeded: np.ndarray) -> None:
            est = gen.point_camera_xyz
            # Where the gripper's visible points are now (the body under their pixel): truth follows a
            # point's body from when it was seeded, so a point sliding from a finger onto the wrist
            # (one rigid RoI to the gates) shows here and nowhere else.
            on = gripper & flow.visible
            geom = _pixels(seg.render(env.data), gen.point_pixels[on])
            body_now = np.where(geom >= 0, env.model.geom_bodyid[np.maximum(geom, 0)], -1)
            finger_share = float(np.isin(body_now, fingers).mean()) if on.any() else None
            true_cam = (truth.positions(env.data) - trans) @ rot
            true_ideal = (true_cam @ rot.T + trans) @ ideal_inv[:3, :3].T + ideal_inv[:3, 3]
            summ = roi_summaries(flow, config.min_visible)
            row: dict[str, Any] = {}
            for i, n in enumerate(names):
                members = roi_of == i
                has_truth = np.isfinite(true_cam).all(axis=1)
                m = members & flow.visible & has_truth
                err = (
                    float(np.linalg.norm(np.median(est[m], axis=0) - np.median(true_cam[m], axis=0)))
                    if m.sum() >= config.min_visible
                    else None
                )
                # Flow and ideal summaries over the same points (those on some body), so their
                # difference is the perception error alone.
                both = members & has_truth
                ideal = summarize_points(n, true_ideal[both], flow.visible[both], config.min_visible)
                seen = summarize_points(n, flow.points[both], flow.visible[both], config.min_visible)
                vis_i = members & flow.visible
                purity = float(np.isin(truth.body[vis_i], list(roi_bodies[n])).mean()) if vis_i.any() else None
                row[n] = {
                    "error": err,
                    "visible": int(flow.roi_visible(n).sum()),
                    "roi_visible": bool(summ[n].visible and seen.visible),
                    "purity": purity,
                    "centroid": seen.centroid.tolist(),
                    "centre": seen.centre.tolist(),
                    "carried": (flow.centre(n) if flow.centre(n) is not None else np.full(3, np.nan)).tolist(),
                    "ideal_centroid": ideal.centroid.tolist(),
                    "ideal_centre": ideal.centre.tolist(),
                }
            row["gripper"]["finger_share"] = finger_share
            # This frame's twist of each RoI over the points seen now and one frame ago (module doc).
            fresh = np.zeros(len(flow.points), dtype=bool)
            fresh[reseeded] = True
            if previous:
                seen_twice = flow.visible & previous["visible"] & ~fresh
                # The same over the RoI's points that lie on its own bodies only: what tracking makes of a
                # body's turn, apart from what points on something else (fingers on a bulb) add.
                on_own = np.array([b in roi_bodies[names[r]] for b, r in zip(truth.body, roi_of, strict=True)])
                for key, now, before, pairs in (
                    ("turn_step", flow.points, previous["points"], seen_twice),
                    ("ideal_turn_step", true_ideal, previous["ideal"], seen_twice),
                    ("own_turn_step", flow.points, previous["points"], seen_twice & on_own),
                    ("ideal_own_turn_step", true_ideal, previous["ideal"], seen_twice & on_own),
                ):
                    now_flow, before_flow = (MotionFlow(names, flow.counts, p, pairs) for p in (now, before))
                    for i, n in enumerate(names):
                        counted = int((pairs & (roi_of == i)).sum()) >= 3
                        row[n][key] = rotation_about_axis(now_flow, before_flow, n, "z") if counted else 0.0
            previous.update(points=flow.points.copy(), visible=flow.visible.copy(), ideal=true_ideal)
            row["true_turn"] = float(env.task.turned(env.data)) if hasattr(env.task, "turned") else None
            row["gripper"]["tool_error"] = (
                None if tool is None or not flow.visible[tool] else float(np.linalg.norm(est[tool] - true_cam[tool]))
            )
            if tool is not None:  # canonical-frame tool point, flow and ideal, for the cross-variant comparison
                row["gripper"]["tool"] = flow.points[tool].tolist() if flow.visible[tool] else [np.nan] * 3
                row["gripper"]["ideal_tool"] = true_ideal[tool].tolist()
            frames.append(row)

        record(flow, np.zeros(0, dtype=int))
        step = 0
        while True:
            obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
            step += 1
            t0 = time.perf_counter()
            flow = gen.step(obs["rgb"], obs["depth"], step * STEP_NS)
            step_seconds.append(time.perf_counter() - t0)
            if len(gen.reseeded):
                idx = gen.reseeded
                truth.attach(
                    idx,
                    gen.point_camera_xyz[idx] @ rot.T + trans,
                    _pixels(seg.render(env.data), gen.point_pixels[idx]),
                    env.data,
                )
            record(flow, gen.reseeded)
            if terminated or truncated or (max_steps is not None and step >= max_steps):
                break
        return {
            "task": task,
            "variant": variant,
            "seed": seed,
            "steps": step,
            "success": bool(info["success"]),
            "relocation": relocation,
            "frame_error": frame_error,
            "names": list(names),
            "frames": frames,
            "step_ms_p50": 1000 * float(np.median(step_seconds)),
            "step_ms_p99": 1000 * float(np.percentile(step_seconds, 99)),
        }
    finally:
        seg.close()
        env.close()


def summarise_errors(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Per RoI: median/p90 centroid error (cm) and visible share over all frames of the episodes."""
    out: dict[str, Any] = {}
    for name in episodes[0]["names"]:
        errs = [f[name]["error"] for e in episodes for f in e["frames"] if f[name]["error"] is not None]
        total = sum(len(e["frames"]) for e in episodes)
        purity = [f[name]["purity"] for e in episodes for f in e["frames"] if f[name]["purity"] is not None]
        visible = [f[name]["visible"] for e in episodes for f in e["frames"]]
        out[name] = {
            "median_cm": 100 * float(np.median(errs)) if errs else None,
            "purity": float(np.mean(purity)) if purity else None,
            "visible_median": float(np.median(visible)),
            "p90_cm": 100 * float(np.percentile(errs, 90)) if errs else None,
            "measured_frames": len(errs),
            "frames": total,
        }
    return out


def tool_error(episodes: list[dict[str, Any]]) -> dict[str, float | None]:
    """Median and p90 distance (cm) of the tool point from the true fingertip midpoint, over all frames."""
    errs = [f["gripper"]["tool_error"] for e in episodes for f in e["frames"] if f["gripper"]["tool_error"] is not None]
    if not errs:
        return {"median_cm": None, "p90_cm": None}
    return {"median_cm": 100 * float(np.median(errs)), "p90_cm": 100 * float(np.percentile(errs, 90))}


def finger_share(episodes: list[dict[str, Any]]) -> dict[str, float]:
    """Mean share of the gripper's visible points on its fingers in the first and the last frame."""
    return {
        when: float(np.mean([e["frames"][i]["gripper"]["finger_share"] or 0.0 for e in episodes]))
        for when, i in (("first", 0), ("last", -1))
    }


def turn_seen(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Per RoI and seed: the summed frame-to-frame twist about the canonical z (rad) of the tracked
    points ("flow") and of their true positions ("ideal"), and the sim's own turn count where it
    keeps one ("true": the bulb's, else None)."""
    out: dict[str, Any] = {
        n: {key: [float(sum(f[n].get(f"{prefix}turn_step", 0.0) for f in e["frames"])) for e in episodes]
            for key, prefix in (("flow", ""), ("ideal", "ideal_"), ("own_flow", "own_"), ("own_ideal", "ideal_own_"))}
        for n in episodes[0]["names"]
    }
    out["true"] = [e["frames"][-1]["true_turn"] for e in episodes]
    return out


def _series(frames: list[dict[str, Any]], name: str, key: str) -> np.ndarray:
    return np.array([f[name][key] for f in frames], dtype=float)


def _median_norm(d: np.ndarray) -> float | None:
    n = np.linalg.norm(d, axis=-1) if d.ndim > 1 else np.abs(d)
    n = n[np.isfinite(n)]
    return 100 * float(np.median(n)) if len(n) else None


def _difference(flow_b: np.ndarray, flow_o: np.ndarray, ideal_b: np.ndarray, ideal_o: np.ndarray,
                steps: np.ndarray) -> dict[str, Any]:
    """Median other-minus-base difference over ``steps`` (cm): of the flow, of the ideal, and of the part
    perception adds (flow - ideal)."""
    flow_b, flow_o, ideal_b, ideal_o = flow_b[steps], flow_o[steps], ideal_b[steps], ideal_o[steps]
    return {
        "steps": int(steps.sum()),
        "flow_cm": _median_norm(flow_o - flow_b),
        "ideal_cm": _median_norm(ideal_o - ideal_b),
        "perception_cm": _median_norm((flow_o - ideal_o) - (flow_b - ideal_b)),
    }


def compare(base: dict[str, Any], other: dict[str, Any], object_roi: str) -> dict[str, Any]:
    """Cross-variant difference per RoI (median over aligned steps, cm), for the median centroid
    and the extent centre: the flow's ("flow"), the same points' true positions in the true frame
    ("ideal": what perfect tracking and a perfect frame would give — the physical part), and the
    difference of the two ("perception": the part tracking and frame errors add)."""
    n = min(len(base["frames"]), len(other["frames"]))
    fb, fo = base["frames"][:n], other["frames"][:n]
    out: dict[str, Any] = {"steps_compared": n}
    for name in base["names"]:
        # Only steps where the RoI is tracked in both episodes: a lost RoI's last known place is a
        # flag, not a measurement.
        both = np.array([b[name]["roi_visible"] and o[name]["roi_visible"] for b, o in zip(fb, fo, strict=True)])
        # (row key, the flow's quantity, its ideal, relative to t = 0). The carried centre's ideal is
        # the ideal median's: the truth of a point carried by a multi-body RoI's motion is not defined.
        for key, source, ideal, relative in (("centroid", "centroid", "centroid", False),
                                             ("centre", "centre", "centre", False),
                                             ("carried", "carried", "centroid", False),
                                             ("displacement", "centroid", "centroid", True),
                                             ("carried displacement", "carried", "centroid", True)):
            series = {(kind, which): _series(frames, name, field)
                      for kind, field in (("flow", source), ("ideal", f"ideal_{ideal}"))
                      for which, frames in (("b", fb), ("o", fo))}
            if relative:  # the motion since the first frame: o_t - o_0
                series = {k: v - v[0] for k, v in series.items()}
            out.setdefault(name, {})[key] = _difference(
                series["flow", "b"], series["flow", "o"], series["ideal", "b"], series["ideal", "o"], both
            )
    # The tool point is one physical point (the fingertips' midpoint), whichever faces the camera samples.
    if "tool" in fb[0]["gripper"]:
        flow_b, flow_o = _series(fb, "gripper", "tool"), _series(fo, "gripper", "tool")
        ideal_b, ideal_o = _series(fb, "gripper", "ideal_tool"), _series(fo, "gripper", "ideal_tool")
        seen = np.isfinite(flow_b).all(axis=1) & np.isfinite(flow_o).all(axis=1)
        out["gripper"]["tool point"] = _difference(flow_b, flow_o, ideal_b, ideal_o, seen)
    # A relative quantity needs no frame at all: the gripper-object distance over time.
    both = np.array(
        [all(f[r]["roi_visible"] for f in (b, o) for r in ("gripper", object_roi)) for b, o in zip(fb, fo, strict=True)]
    )
    out[f"gripper-{object_roi} distance"] = {}
    for source in ("centroid", "carried"):
        dist = {}
        for label, key in (("flow", source), ("ideal", "ideal_centroid")):
            for which, frames in (("b", fb), ("o", fo)):
                dist[label + which] = np.linalg.norm(
                    _series(frames, "gripper", key) - _series(frames, object_roi, key), axis=1)
        out[f"gripper-{object_roi} distance"][source] = _difference(
            dist["flowb"], dist["flowo"], dist["idealb"], dist["idealo"], both)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--max-steps", type=int, default=None, help="cut episodes after this many steps")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    parser.add_argument("--tool-turns", action="store_true", help="the tool point follows the wrist's turn too")
    args = parser.parse_args(argv)
    config = FlowConfig(tool_turns=args.tool_turns)
    results: dict[str, Any] = {"image_size": args.image_size, "seeds": args.seeds, "config": vars(config), "tasks": {}}
    t_start = time.time()
    for task in args.tasks:
        specs = {"default": reference_spec_from_sim(task, args.image_size)}
        object_roi = next(n for n in task_rois(task).rois if n != "gripper")
        per_variant: dict[str, list[dict[str, Any]]] = {}
        for variant in args.variants:
            per_variant[variant] = [
                run_episode(task, variant, s, args.image_size, specs, config, args.max_steps) for s in args.seeds
            ]
        table: dict[str, Any] = {}
        for variant, eps in per_variant.items():
            table[variant] = {
                "errors": summarise_errors(eps),
                "finger_share": finger_share(eps),
                "tool_error": tool_error(eps),
                "turn": turn_seen(eps),
                "relocation_used": [e["relocation"]["used"] for e in eps],
                "relocation": [e["relocation"] for e in eps],
                "frame_error": [e["frame_error"] for e in eps],
                "success": [e["success"] for e in eps],
                "steps": [e["steps"] for e in eps],
                "step_ms_p50": float(np.median([e["step_ms_p50"] for e in eps])),
                "step_ms_p99": float(np.max([e["step_ms_p99"] for e in eps])),
            }
        invariance = {}
        if "default" in per_variant:
            for variant in ("position2", "view1"):
                if variant in per_variant:
                    invariance[variant] = [
                        compare(b, o, object_roi)
                        for b, o in zip(per_variant["default"], per_variant[variant], strict=True)
                    ]
        results["tasks"][task] = {"variants": table, "invariance": invariance}
        _print_task(task, table, invariance)
    results["seconds"] = time.time() - t_start
    if args.out:
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


def _fmt(value: float | None, width: int = 6) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:>{width}.2f}"


def _print_task(task: str, table: dict[str, Any], invariance: dict[str, Any]) -> None:
    names = list(next(iter(table.values()))["errors"])
    print(
        f"\n== {task}: RoI-centroid error vs truth, cm: median (p90) [share of visible points on the RoI's "
        "own bodies]; share of the gripper's tracked points on its fingers, first -> last frame; the tool "
        "point's distance from the true fingertip midpoint, median (p90); relocation used per seed; canonical "
        "frame error (origin, yaw) per seed"
    )
    print(f"{'variant':<10}" + "".join(f"{n:>23}" for n in names) + "    fingers      tool point   relocation")
    for variant, row in table.items():
        cells = "".join(
            f"{_fmt(row['errors'][n]['median_cm'])} ({_fmt(row['errors'][n]['p90_cm'], 5)}) "
            f"[{row['errors'][n]['purity'] or 0:.2f}] "
            for n in names
        )
        frame = "  ".join(f"{f['origin_cm']:.1f}cm/{f['yaw_deg']:.1f}°" for f in row["frame_error"])
        share, tip = row["finger_share"], row["tool_error"]
        print(f"{variant:<10}{cells} {share['first']:.2f}->{share['last']:.2f}  {_fmt(tip['median_cm'], 5)} "
              f"({_fmt(tip['p90_cm'], 5)})  {','.join(row['relocation_used'])}  frame err {frame}")
    for prefix, which in (("", "all its points"), ("own_", "only its points on its own bodies")):
        print(f"-- turn about the table's normal, rad, summed frame to frame, {which}: flow / ideal per seed "
              "(sim's own count)")
        for variant, row in table.items():
            turn = row["turn"]
            cells = "   ".join(
                f"{n} " + " ".join(f"{a:+.2f}/{b:+.2f}" for a, b in zip(turn[n][f"{prefix}flow"],
                                                                       turn[n][f"{prefix}ideal"], strict=True))
                for n in names
            )
            true = "" if turn["true"][0] is None else "   (sim " + " ".join(f"{t:+.2f}" for t in turn["true"]) + ")"
            print(f"{variant:<10}{cells}{true}")
    for variant, comps in invariance.items():
        keys = [k for k in comps[0] if k != "steps_compared"]
        print(
            f"-- {variant} vs default, canonical frame, median over the steps where both track the RoI, cm: "
            "flow / ideal / perception [steps compared / steps] per seed (ideal: true positions of the tracked "
            "points in the true frame; perception = flow - ideal)"
        )
        for k in keys:
            for summary in comps[0][k]:
                vals = "  ".join(
                    f"{_fmt(c[k][summary]['flow_cm'], 5)} /{_fmt(c[k][summary]['ideal_cm'], 5)} /"
                    f"{_fmt(c[k][summary]['perception_cm'], 5)} [{c[k][summary]['steps']}/{c['steps_compared']}]"
                    for c in comps
                )
                print(f"   {k + ' ' + summary:<34}{vals}")


if __name__ == "__main__":
    sys.exit(main())
