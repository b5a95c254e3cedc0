"""Does RLPD on the FLORA reward learn a sim task in 12,000 env steps (paper VI-B, Box-Open on the real robot)?

12,000 env steps are 20 minutes of robot time at 10 Hz, the paper's real-robot budget. For each
reward in ``--rewards`` the same run design trains RLPD from scratch on the same 5 demonstrations
(the demo buffer: the same transitions, relabelled with that reward) and evaluates the
deterministic policy on fresh seeds every ``--eval-every`` env steps and at the end:

* ``flora``  — the learned artifact: φ from its program on the tracked flow, PBRS-MS (the graph's
  potential + reward nodes: :class:`flora.reward.EpisodePotential` / :class:`flora.reward.EpisodeReward`;
  demos relabelled by :func:`flora.rl.demo_bags.demo_episodes`);
* ``sparse`` — the success signal only: R_t = 1 on the success step (which ends the episode), else 0;
* ``dense``  — privileged upper bound: the *same* PBRS-MS (the artifact's γ, K, φ_max and bonuses,
  :class:`flora.shaping.PBRSMS`) over the sim's ground-truth progress, φ_true = progress · φ_max, plus
  the success reward. Only the potential differs from ``flora``; the policy never sees ground truth.

Where the task reward R (the success that ends an episode) comes from, ``--success``:

* ``sim`` (default) — the sim's own success flag;
* ``classifier`` — a success classifier trained on the 5 demos' frames
  (:mod:`flora.learning.success_classifier`, ``flora success train``), as on hardware and as in the
  paper's real-robot comparison, whose "Sparse" baseline is a classifier-based R ∈ {0, 1}. Every
  reward kind then gets R (and its episode end) from the classifier's score on the camera frame,
  the demos are relabelled with it too (cut at the frame it first declares success), and FLORA
  differs from sparse only by its shaping. Evaluation still counts the sim's true success.

The loop runs the node graph's code in one process, without ROS: the sim arm behind its driver
interface (:class:`flora.robot.sim_driver.SimArmDriver`, what ``sim_franka`` wraps), the bridge's
:class:`flora.robot.safety.SafetyFilter` (``franka_bridge``), the Flow-Generator on each rendered
RGB-D frame (``tracker``), the reward of the chosen kind (``potential`` + ``reward``), and the learner
node's :class:`flora.rl.transitions.TransitionAssembler` + :class:`flora.rl.learner.RLPDLearner` with
the node's action scaling (:func:`flora.rl.actions.to_physical`). In lockstep the graph adds only
transport (messages carry the same numbers between these calls), so a run here learns what
``flora demo`` would, faster and deterministically.

Without ``--artifact`` the bench records 5 scripted demos, makes the task's RoI spec and runs
``flora learn`` once, cached under ``bench/results/rl_sim_cache/<task>/seed<seed>`` (the demos and the
learning seed follow ``--seed``, so each seed has its own). With ``--artifact`` (e.g.
the default variant's artifact on ``--variant position1``: zero-shot reuse) the demos are the bags
named in the artifact's provenance when they exist, else the cached/recorded ones. The sim's episodes
are relocated against the default variant's RoI spec; ``--roi-reference variant`` re-references it on
the trained variant's own first frame (what an operator does for a new camera or object: the
classical relocator cannot find an object that looks different from the reference), still with the
same artifact. A run whose flow cannot start on 20 episodes in a row stops and says why.

Run: ``MUJOCO_GL=egl nice -n 5 .venv/bin/python bench/rl_sim.py --task box_open --env-steps 12000``
(writes ``bench/results/rl_sim_<task>_<variant>.json`` and a PNG next to it). ``--trace T.jsonl`` also writes
every frame — the action, the potential, stage, milestone and reward, the RoIs' carried centres, the sim's
true progress and keypoints — for ``bench/rl_trace.py`` (was the reward earned?) and
``bench/flow_under_exploration.py`` (replays the episodes: did the flow move what the sim did not?).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from flora.artifact import RewardArtifact
from flora.eval.results import write_json
from flora.flow.canonical import CanonicalFrameError
from flora.flow.generator import FlowConfig, FlowError, FlowGenerator
from flora.flow.motion_flow import MotionFlow
from flora.flow.relocate import RelocationError
from flora.flow.roi import RoiSpec
from flora.learning.success_classifier import SuccessClassifier, classifier_judge
from flora.rl.actions import ROTATION_SCALE, TRANSLATION_SCALE
from flora.rl.config import RLPDConfig
from flora.rl.demo_bags import DemoRecord, read_demo_bags
from flora.rl.demos import DemoEpisode, demo_buffer
from flora.rl.episode_replay import step_arm
from flora.rl.learner import RLPDLearner
from flora.rl.observation import FEATURES_PER_ROI
from flora.rl.transitions import Observation, Transition, TransitionAssembler
from flora.robot.safety import BridgeLimits, SafetyFilter
from flora.robot.sim_driver import SimArmDriver
from flora.shaping import PBRSMS, PBRSMSConfig, shape_trajectory
from flora.sim import episode_time_limit
from flora.sim.record import ACTIONS_FORMAT

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
REWARDS = ("flora", "sparse", "dense")
PROPRIO_DIM = 8  # the learner node's: TCP position (3), quaternion x y z w (4), gripper width (1)
NS_PER_S = 1_000_000_000
MAX_FAILED_STARTS_IN_A_ROW = 20  # episodes whose flow cannot start before the run stops, naming why
EVAL_SEED_BASE = 100_000  # evaluation seeds: never used by the demos (0..) or training episodes (seed + e)


# --- rewards -----------------------------------------------------------------------------------------
class OnlineReward:
    """One episode's reward of one kind; ``step`` gets the new frame's flow and the sim's info."""

    def __init__(self, kind: str, artifact: RewardArtifact, classifier: SuccessClassifier | None = None,
                 confirm_success: bool = False, success_frames: int = 1) -> None:
        from flora.reward import EpisodePotential, EpisodeReward

        if kind not in REWARDS:
            raise ValueError(f"unknown reward {kind!r}; known: {', '.join(REWARDS)}")
        self.kind = kind
        self.classifier = classifier  # None: the sim's success flag is R
        # The success node's own judge of the classifier's scores (classifier_frames = success_frames).
        self._judge = None if classifier is None else classifier_judge(classifier.config.threshold, success_frames)
        self._episode, self._t = 0, 0
        self.artifact = artifact
        self.phi_max = artifact.phi_max
        self._potential = EpisodePotential(artifact) if kind == "flora" else None
        # Only FLORA's reward has a program whose stage can confirm a success (EpisodeReward).
        self._flora = EpisodeReward(artifact, confirm_success=confirm_success) if kind == "flora" else None
        self._dense: PBRSMS | None = PBRSMS.from_config(artifact.shaping_config()) if kind == "dense" else None
        self.last: dict[str, Any] = {}  # the last frame's potential, stage and milestone (for --trace)

    def start(self, flow0: MotionFlow, info: dict) -> None:
        self._episode, self._t = self._episode + 1, 0
        if self._judge is not None:
            self._judge.start(self._episode)
        if self._potential is not None:
            value = self._potential.start(flow0)
            self._flora.start(value.potential)
            self.last = {"potential": value.potential, "stage": value.stage, "milestone": 0}
        elif self._dense is not None:
            self._dense.reset(info["ground_truth"]["progress"] * self.phi_max)
            self.last = {"potential": info["ground_truth"]["progress"] * self.phi_max, "milestone": 0}

    def step(self, flow: MotionFlow, info: dict, rgb: np.ndarray) -> tuple[float, bool]:
        """(shaped reward of the transition into this frame, done); success ends the episode (terminal)."""
        self._t += 1
        score, success = None, bool(info["success"])
        if self._judge is not None:
            score = self.classifier.score(rgb)
            self._judge.classifier(score, now=0.0)
            success = self._judge.frame(self._episode, self._t, self._t, 0.0, now=0.0)
        if self._potential is not None:
            value = self._potential(flow)
            shaped = self._flora.step(value.potential, success, value.stage)  # confirms it, with confirm_success
            # "signal": what the success source said, before any confirmation (--trace shows which one ended it)
            self.last = {"potential": value.potential, "stage": value.stage, "milestone": shaped.milestone,
                         "signal": success, "score": score}
            return float(shaped.reward), self._flora.done  # a confirmed success ends the episode
        if self._dense is not None:
            phi = info["ground_truth"]["progress"] * self.phi_max
            shaped = self._dense.step(phi, env_reward=float(success), terminal=success)
            self.last = {"potential": phi, "milestone": shaped.milestone}
            return float(shaped.reward), success
        return float(success), success


def relabel(record: DemoRecord, kind: str, shaping: PBRSMSConfig) -> DemoEpisode:
    """The demo's transitions with reward ``kind`` (the online :class:`OnlineReward`'s, offline)."""
    env_rewards = record.successes[1:].astype(float)
    if kind == "flora":
        return DemoEpisode.relabelled(record.observations, record.actions, record.potentials, shaping,
                                      record.terminated, env_rewards=env_rewards)
    if kind == "sparse":
        return DemoEpisode(record.observations, record.actions, env_rewards, record.terminated)
    if record.oracle_progress is None:
        raise ValueError(f"{record.bag}: no ground-truth progress in the bag; the dense reward needs it")
    phis = np.asarray(record.oracle_progress, float) * shaping.phi_max
    rewards = shape_trajectory(shaping, phis, env_rewards, terminal_last=record.terminated)["reward"]
    return DemoEpisode(record.observations, record.actions, rewards, record.terminated)


def as_classified(record: DemoRecord, classifier: SuccessClassifier, final_stage: int | None = None,
                  success_frames: int = 1) -> DemoRecord | None:
    """The demo as the success classifier sees it: success where it first declares it, the demo cut there.

    ``success_frames``: the score at or above the threshold that many frames in a row (the success node's
    ``classifier_frames``). With ``final_stage`` (``--confirm-success``), only where the artifact's stage is at
    least that on the same frame (:class:`flora.reward.EpisodeReward`'s ``confirm_success``). None when it declares
    success on the very first frame (no transition would be left)."""
    from flora.bags import BagReader
    from flora.learning.success_classifier import verdicts
    from flora.robot.topics import CameraTopics
    from flora_msgs_py import sensors

    assert record.stamps_ns is not None
    wanted = {int(s) for s in record.stamps_ns}
    frames = {m.stamp_ns: sensors.image_from_msg(m.msg) for m in BagReader(record.bag).messages([CameraTopics().color])
              if m.stamp_ns in wanted}
    missing = wanted - set(frames)
    if missing:
        raise ValueError(f"{record.bag}: no colour frame at {len(missing)} of its flow stamps")
    scores = classifier.scores(np.stack([frames[int(s)] for s in record.stamps_ns]))
    declared = verdicts(scores, classifier.config.threshold, success_frames)
    if final_stage is not None:
        if record.stages is None:
            raise ValueError(f"{record.bag}: no stages in the demo record; a success cannot be confirmed")
        declared &= record.stages >= final_stage
    hits = np.flatnonzero(declared)
    first = int(hits[0]) if len(hits) else None
    if first == 0:
        return None
    end = len(record.successes) if first is None else first + 1
    successes = np.zeros(end, bool)
    if first is not None:
        successes[first] = True
    return DemoRecord(record.bag, record.observations[:end], record.actions[:end - 1], record.potentials[:end],
                      successes, None if record.oracle_progress is None else record.oracle_progress[:end],
                      record.stamps_ns[:end], None if record.stages is None else record.stages[:end])


# --- the graph's path, in one process ------------------------------------------------------------------
class LockstepSim:
    """sim_franka + franka_bridge + tracker + potential/reward + the learner's transition assembly."""

    def __init__(self, task: str, variant: str, roi_spec: RoiSpec, roi_names: Sequence[str], reward: OnlineReward,
                 image_size: int = 224, max_episode_steps: int = 100, translation_scale: float = TRANSLATION_SCALE,
                 rotation_scale: float = ROTATION_SCALE, trace: TextIO | None = None) -> None:
        from flora.sim import make_env

        self.env = make_env(task, variant, image_size=image_size)
        self.driver = SimArmDriver(self.env)
        self.bridge = SafetyFilter(BridgeLimits())
        self.generator = FlowGenerator(roi_spec, FlowConfig())
        self.roi_names = list(roi_names)
        self.reward = reward
        self.max_episode_steps = max_episode_steps
        self.translation_scale, self.rotation_scale = translation_scale, rotation_scale
        self.rotation = bool(self.env.rotation)
        self.assembler = TransitionAssembler(self.roi_names, max_episode_steps)
        self.step_ns = int(NS_PER_S / self.env.config.control_hz)
        self.clock_ns = 0
        self.failed_starts: list[tuple[int, str]] = []
        self.timings = {"sim": 0.0, "flow": 0.0, "reward": 0.0}
        self.obs: Observation | None = None
        self.last_success = False
        self.max_progress = 0.0  # ground truth, reported only (never observed, never rewarded except by dense)
        self.trace = trace  # JSON lines, one per frame: what the reward saw against the sim's truth
        self.episode_seed = -1
        self.phase = "train"

    @property
    def act_dim(self) -> int:
        return (6 if self.rotation else 3) + 1

    @property
    def obs_dim(self) -> int:
        return PROPRIO_DIM + FEATURES_PER_ROI * len(self.roi_names)

    def _trace(self, step, flow: MotionFlow, reward: float, action: np.ndarray | None = None) -> None:
        truth = step.info["ground_truth"]
        centres = {} if flow.centres is None else {
            n: [round(float(v), 4) for v in c] for n, c in zip(flow.names, flow.centres, strict=True)}
        visible = {n: round(float(flow.roi_visible(n).mean()), 3) if flow.roi_visible(n).size else 0.0
                   for n in flow.names}
        row = {"phase": self.phase, "seed": self.episode_seed, "t": self.generator.step_index,
               "reward": round(reward, 5), "success": bool(step.info["success"]),
               **{k: round(float(v), 5) if isinstance(v, float) else v for k, v in self.reward.last.items()},
               "action": None if action is None else [float(a) for a in action],  # unrounded: replays repeat it
               "gt_progress": round(float(truth["progress"]), 4), "gt_stage": int(truth["stage_now"]),
               "centres": centres, "visible": visible,
               "keypoints": {k: [round(float(v), 4) for v in np.ravel(x)] for k, x in truth["keypoints"].items()}}
        self.trace.write(json.dumps(row) + "\n")

    def _frame(self, step, flow: MotionFlow) -> None:
        pose = self.driver.measured()
        proprio = np.concatenate([pose.position, pose.quaternion, [float(step.obs["gripper_width"][0])]])
        self.assembler.add_proprio(self.clock_ns, proprio)
        self.assembler.add_flow(self.clock_ns, self.generator.step_index, flow)

    def reset(self, seed: int) -> bool:
        """Start an episode; False when the flow cannot start on its first frame (relocation failed)."""
        t0 = time.perf_counter()
        step = self.driver.reset(seed=seed)
        self.clock_ns += NS_PER_S  # a gap between episodes, as the sim node keeps
        t1 = time.perf_counter()
        self.timings["sim"] += t1 - t0
        try:
            flow0 = self.generator.start(step.obs["rgb"], step.obs["depth"], self.env.camera_intrinsics(),
                                         self.clock_ns)
        except (RelocationError, CanonicalFrameError, FlowError, ValueError) as exc:
            self.failed_starts.append((seed, f"{type(exc).__name__}: {exc}"))
            return False
        t2 = time.perf_counter()
        self.timings["flow"] += t2 - t1
        self.reward.start(flow0, step.info)
        self.timings["reward"] += time.perf_counter() - t2
        self.assembler.start_episode(self.clock_ns)
        self.max_progress = float(step.info["ground_truth"]["progress"])
        self.episode_seed = int(seed)
        if self.trace is not None:
            self._trace(step, flow0, 0.0)
        self._frame(step, flow0)
        self.obs, closed = self.assembler.poll()
        assert self.obs is not None and closed is None
        self.last_success = False
        return True

    def step(self, action: np.ndarray) -> Transition:
        """Act on the current observation; the transition it closes (``self.obs`` is None once it ended)."""
        assert self.obs is not None, "reset() first"
        self.assembler.act(self.obs.stamp_ns, action)
        t0 = time.perf_counter()
        step = step_arm(self.driver, self.bridge, action, self.clock_ns / NS_PER_S, self.translation_scale,
                        self.rotation_scale)
        self.clock_ns += self.step_ns
        t1 = time.perf_counter()
        flow = self.generator.step(step.obs["rgb"], step.obs["depth"], self.clock_ns)
        t2 = time.perf_counter()
        reward, done = self.reward.step(flow, step.info, step.obs["rgb"])
        t3 = time.perf_counter()
        self.timings["sim"] += t1 - t0
        self.timings["flow"] += t2 - t1
        self.timings["reward"] += t3 - t2
        self.max_progress = max(self.max_progress, float(step.info["ground_truth"]["progress"]))
        if self.trace is not None:
            self._trace(step, flow, reward, action)
        self._frame(step, flow)
        self.assembler.add_reward(self.clock_ns, reward, bool(step.info["success"]), done)
        self.obs, closed = self.assembler.poll()
        assert closed is not None, "lockstep: every frame after an action closes a transition"
        self.last_success = closed.success
        return closed

    def close(self) -> None:
        self.env.close()


# --- training and evaluation ------------------------------------------------------------------------------
def evaluate(learner: RLPDLearner, sim: LockstepSim, seeds: Sequence[int]) -> dict[str, Any]:
    """Deterministic policy on ``seeds`` (no learning); episodes whose flow cannot start are counted apart."""
    successes, returns, lengths, progress, skipped, episodes = [], [], [], [], [], []
    sim.phase = "eval"
    for seed in seeds:
        if not sim.reset(seed):
            skipped.append(seed)
            continue
        total, steps, succeeded = 0.0, 0, False
        while sim.obs is not None and not succeeded:  # the sim's success ends it, whatever gives R
            closed = sim.step(learner.act(sim.obs.vector, deterministic=True))
            total += closed.reward
            steps += 1
            succeeded = bool(closed.success)
        successes.append(succeeded)
        progress.append(sim.max_progress)
        returns.append(total)
        lengths.append(steps)
        episodes.append({"seed": int(seed), "success": successes[-1], "max_progress": round(float(progress[-1]), 4),
                         "return": round(total, 4), "steps": steps})
    sim.phase = "train"
    n = len(successes)
    return {"episodes": n, "successes": int(sum(successes)), "success_rate": (sum(successes) / n) if n else 0.0,
            "mean_return": float(np.mean(returns)) if returns else 0.0,
            "mean_length": float(np.mean(lengths)) if lengths else 0.0,
            "mean_max_progress": float(np.mean(progress)) if progress else 0.0, "skipped_seeds": skipped,
            "per_episode": episodes}  # which seeds fail, and how far they got


@dataclass
class RunResult:
    reward: str
    curve: list[dict[str, Any]] = field(default_factory=list)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    final: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    train_wall_s: float = 0.0
    timings_s: dict[str, float] = field(default_factory=dict)
    critic_updates: int = 0
    actor_updates: int = 0
    failed_starts: list = field(default_factory=list)
    last_metrics: dict[str, float] = field(default_factory=dict)


def train(kind: str, records: Sequence[DemoRecord], artifact: RewardArtifact, roi_spec: RoiSpec,
          args: argparse.Namespace, config: RLPDConfig,
          on_point: Callable[[RunResult], None] | None = None,
          classifier: SuccessClassifier | None = None) -> RunResult:
    """One run: RLPD from scratch with reward ``kind`` for ``args.env_steps``, evaluated along the way.

    ``on_point`` gets the result so far after every intermediate evaluation (the bench writes a partial JSON then,
    so a run cut short still reports its curve)."""
    started = time.monotonic()
    roi_names = list(artifact.roi_spec["names"])
    trace, trace_path = None, getattr(args, "trace", None)
    if trace_path is not None:
        path = trace_path if len(args.rewards) == 1 else trace_path.with_name(f"{trace_path.stem}_{kind}.jsonl")
        path.parent.mkdir(parents=True, exist_ok=True)
        trace = path.open("w", encoding="utf-8")
    reward = OnlineReward(kind, artifact, classifier, confirm_success=getattr(args, "confirm_success", False),
                          success_frames=getattr(args, "success_frames", 1))
    sim = LockstepSim(args.task, args.variant, roi_spec, roi_names, reward,
                      image_size=args.image_size, max_episode_steps=args.max_episode_steps, trace=trace)
    episodes = [relabel(r, kind, artifact.shaping_config()) for r in records]
    learner = RLPDLearner(sim.obs_dim, sim.act_dim, config, demo_buffer=demo_buffer(episodes))
    eval_seeds = [EVAL_SEED_BASE + args.seed * 1000 + i for i in range(args.eval_episodes)]
    curve_seeds = eval_seeds[: args.curve_episodes or args.eval_episodes]
    result = RunResult(kind)
    update_s = eval_s = 0.0
    bar = _progress_bar(args.env_steps, f"{args.task}/{args.variant} {kind}", args.quiet)
    next_eval = args.eval_every if args.eval_every > 0 else args.env_steps + 1
    episode, total, length = 0, 0.0, 0
    action_abs, obs_abs = 0.0, 0.0  # the episode's mean |action| and largest |standardised observation|
    reset_ok = False
    failed_in_a_row = 0
    while learner.env_steps < args.env_steps:
        if not reset_ok:
            reset_ok = sim.reset(args.seed + episode)
            episode += 1
            total, length = 0.0, 0
            action_abs, obs_abs = 0.0, 0.0
            failed_in_a_row = 0 if reset_ok else failed_in_a_row + 1
            if failed_in_a_row >= MAX_FAILED_STARTS_IN_A_ROW:
                raise RuntimeError(
                    f"{args.task}/{args.variant}: the flow could not start on {failed_in_a_row} episodes in a row "
                    f"(last: {sim.failed_starts[-1][1]}); for another camera or object, try --roi-reference variant")
            continue
        action = learner.act(sim.obs.vector)
        action_abs += float(np.abs(action).mean())
        obs_abs = max(obs_abs, float(np.abs(learner.agent.standardise(sim.obs.vector)).max()))
        closed = sim.step(action)
        learner.observe(closed.obs, closed.action, closed.reward, closed.next_obs, closed.terminated, closed.truncated)
        t0 = time.perf_counter()
        learner.train_step()
        update_s += time.perf_counter() - t0
        total += closed.reward
        length += 1
        bar.update(1)
        if sim.obs is None:  # the episode ended
            result.episodes.append({"episode": episode - 1, "seed": args.seed + episode - 1,
                                    "env_steps": learner.env_steps, "steps": length, "return": round(total, 6),
                                    "success": int(closed.success), "max_progress": round(sim.max_progress, 4),
                                    "wall_s": round(time.monotonic() - started - eval_s, 3),
                                    "mean_abs_action": round(action_abs / max(length, 1), 4),
                                    "max_abs_std_obs": round(obs_abs, 2),
                                    **{k: round(float(v), 5) for k, v in learner.last_metrics.items()}})
            recent = result.episodes[-10:]
            bar.set_postfix(train_success=f"{sum(e['success'] for e in recent)}/{len(recent)}",
                            progress=f"{np.mean([e['max_progress'] for e in recent]):.2f}",
                            alpha=f"{learner.agent.temperature:.3f}")
            reset_ok = False
            if learner.env_steps >= next_eval and learner.env_steps < args.env_steps:
                t0 = time.perf_counter()
                point = evaluate(learner, sim, curve_seeds)
                eval_s += time.perf_counter() - t0
                point.update(env_steps=learner.env_steps, train_wall_s=round(time.monotonic() - started - eval_s, 3))
                result.curve.append(point)
                bar.write(f"  {kind} @ {learner.env_steps} env steps: {point['successes']}/{point['episodes']} "
                          f"successes (deterministic), mean return {point['mean_return']:.3f}, "
                          f"mean max progress {point['mean_max_progress']:.2f} (ground truth)")
                while next_eval <= learner.env_steps:
                    next_eval += args.eval_every
                if on_point is not None:
                    result.train_wall_s = time.monotonic() - started - eval_s
                    result.critic_updates = learner.agent.num_critic_updates
                    result.actor_updates = learner.agent.num_actor_updates
                    on_point(result)
    bar.close()
    result.train_wall_s = time.monotonic() - started - eval_s
    t0 = time.perf_counter()
    result.final = evaluate(learner, sim, eval_seeds)
    eval_s += time.perf_counter() - t0
    result.final.update(env_steps=learner.env_steps, train_wall_s=round(result.train_wall_s, 3))
    result.curve.append(result.final)
    result.wall_s = time.monotonic() - started
    result.timings_s = {**{k: round(v, 2) for k, v in sim.timings.items()}, "update": round(update_s, 2),
                        "evaluation": round(eval_s, 2)}
    result.critic_updates = learner.agent.num_critic_updates
    result.actor_updates = learner.agent.num_actor_updates
    result.failed_starts = sim.failed_starts
    result.last_metrics = {k: float(v) for k, v in learner.last_metrics.items()}
    sim.close()
    if trace is not None:
        trace.close()
    return result


def _progress_bar(total: int, desc: str, quiet: bool):
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit="step", disable=quiet, mininterval=5.0, file=sys.stdout)
    except ImportError:
        return _PlainProgress(total, desc, quiet)


class _PlainProgress:
    """tqdm's few methods used here, as plain prints every 500 steps (when tqdm is not installed)."""

    def __init__(self, total: int, desc: str, quiet: bool) -> None:
        self.total, self.desc, self.quiet, self.n, self.postfix = total, desc, quiet, 0, ""

    def update(self, n: int) -> None:
        self.n += n
        if not self.quiet and self.n % 500 == 0:
            print(f"{self.desc}: {self.n}/{self.total} {self.postfix}", flush=True)

    def set_postfix(self, **values: Any) -> None:
        self.postfix = " ".join(f"{k}={v}" for k, v in values.items())

    def write(self, text: str) -> None:
        print(text, flush=True)

    def close(self) -> None:
        pass


# --- demos, RoI spec and artifact (cached) ---------------------------------------------------------------
def prepare(task: str, artifact_path: Path | None, cache: Path, seed: int, demos: int = 5,
            learn_options: Sequence[str] = ()) -> tuple[Path, Path, list[Path]]:
    """(artifact, RoI spec, demo bags): the given artifact's, or recorded and learned once into ``cache``."""
    from flora.cli import main as flora

    cache.mkdir(parents=True, exist_ok=True)
    # The default variant's reference frame, as `flora demo` makes it (variants reuse it: zero-shot).
    roi_spec = cached_roi_spec(task, "default", cache)
    bags: list[Path] = []
    if artifact_path is not None:
        named = [Path(b) for b in RewardArtifact.load(artifact_path).provenance.get("bags", [])]
        named = [b if b.is_absolute() else ROOT / b for b in named]
        if named and all(b.is_file() for b in named):
            bags = named
    if not bags:
        demo_dir = cache / "demos"
        bags = sorted(demo_dir.glob("*.mcap"))
        if bags and not all(_actions_format(b) == ACTIONS_FORMAT for b in bags):
            print(f"rl_sim: {demo_dir} holds demos recorded with older action semantics: recording them again "
                  f"(and learning the cached reward again)", flush=True)
            for b in bags:
                b.unlink()
            (cache / "reward.yaml").unlink(missing_ok=True)
            bags = []
        if len(bags) < demos:
            if flora(["sim", "record", "--task", task, "--episodes", str(demos), "--seed", str(seed),
                      "--out", str(demo_dir)]) != 0:
                raise RuntimeError(f"flora sim record failed for {task}")
            bags = sorted(demo_dir.glob("*.mcap"))
    if artifact_path is None:
        artifact_path = cache / "reward.yaml"
        if not artifact_path.is_file() and flora(
                ["learn", "--bags", *map(str, bags), "--task-spec", task, "--roi-spec", str(roi_spec),
                 "--out", str(artifact_path), "--seed", str(seed), *learn_options]) != 0:
            raise RuntimeError(f"flora learn failed for {task}")
    return artifact_path, roi_spec, bags


def success_classifier(path: Path, bags: Sequence[Path], seed: int) -> SuccessClassifier:
    """The classifier at ``path``, trained there first on ``bags`` (``flora success train``) when it is missing."""
    from flora.cli import main as flora

    if not path.is_file() and flora(["success", "train", "--bags", *map(str, bags), "--out", str(path),
                                     "--seed", str(seed), "--quiet"]) != 0:
        raise RuntimeError(f"flora success train failed on {len(bags)} demos")
    return SuccessClassifier.load(path)


def cached_roi_spec(task: str, variant: str, cache: Path) -> Path:
    """The task's RoI spec referenced on ``variant``'s seed-0 frame (``flora roi from-sim``), made once in ``cache``."""
    from flora.cli import main as flora

    path = cache / (f"{task}.roi.yaml" if variant == "default" else f"{task}.{variant}.roi.yaml")
    if not path.is_file() and flora(["roi", "from-sim", "--task", task, "--variant", variant,
                                     "--out", str(path)]) != 0:
        raise RuntimeError(f"flora roi from-sim failed for {task}/{variant}")
    return path


def _actions_format(bag: Path) -> str:
    from flora.bags import BagReader

    return BagReader(bag).metadata().get("flora.episode", {}).get("actions", "")


# --- report ---------------------------------------------------------------------------------------------
def plot(results: Sequence[RunResult], out: Path, title: str) -> Path:
    from flora.figures import pyplot, save_figure

    plt = pyplot()

    colours = {"flora": "tab:green", "sparse": "tab:grey", "dense": "tab:blue"}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for r in results:
        x = [p["env_steps"] for p in r.curve]
        wall = [p["train_wall_s"] / 60.0 for p in r.curve]
        y = [p["success_rate"] for p in r.curve]
        last = r.final or (r.curve[-1] if r.curve else {"successes": 0, "episodes": 0, "env_steps": 0})
        label = f"{r.reward} ({last['successes']}/{last['episodes']} at {last['env_steps']})"
        for ax, xs in ((axes[0], x), (axes[1], wall)):
            ax.plot(xs, y, "o-", color=colours.get(r.reward), label=label)
    axes[0].set_xlabel("env steps")
    axes[1].set_xlabel("training wall-clock minutes (this machine)")
    for ax in axes:
        ax.set_ylabel("success rate (deterministic policy)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0].legend()
    return save_figure(fig, out, title)


def _result_dict(r: RunResult) -> dict[str, Any]:
    return {"final": r.final, "curve": r.curve, "wall_s": round(r.wall_s, 1), "train_wall_s": round(r.train_wall_s, 1),
            "timings_s": r.timings_s, "critic_updates": r.critic_updates, "actor_updates": r.actor_updates,
            "failed_starts": r.failed_starts, "last_metrics": r.last_metrics, "train_episodes": r.episodes}


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="box_open", help="sim task (default box_open)")
    p.add_argument("--variant", default="default", help="sim variant trained and evaluated on (default: default)")
    p.add_argument("--env-steps", type=int, default=12000, help="training budget per reward (default 12000)")
    p.add_argument("--rewards", default=",".join(REWARDS), help="comma-separated, of flora,sparse,dense (default all)")
    p.add_argument("--eval-episodes", type=int, default=20, help="final evaluation episodes (default 20)")
    p.add_argument("--eval-every", type=int, default=2000,
                   help="env steps between the success curve's evaluation points (0: final only; default 2000)")
    p.add_argument("--curve-episodes", type=int, default=0,
                   help="episodes per intermediate evaluation point: the first of the final seeds (0: all, default)")
    p.add_argument("--utd", type=int, default=None, help="critic updates per env step (default: RLPDConfig's)")
    p.add_argument("--batch-size", type=int, default=None, help="minibatch size (default: RLPDConfig's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the networks, training episodes and demos")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override an RLPDConfig field (repeatable), e.g. --set init_temperature=0.01")
    p.add_argument("--success", choices=("sim", "classifier"), default="sim",
                   help="where R comes from: the sim's success flag (default) or a success classifier trained on "
                        "the demos' frames, as on hardware (the paper's classifier-based sparse R)")
    p.add_argument("--confirm-success", action="store_true",
                   help="FLORA's reward counts a success only on a frame its program puts in the last stage "
                        "(flora.reward.EpisodeReward's confirm_success; the demos are cut where it is confirmed); "
                        "sparse and dense take R as it comes")
    p.add_argument("--success-frames", type=int, default=1,
                   help="with --success classifier: frames in a row the classifier's score must be at or above its "
                        "threshold before it declares success (the success node's classifier_frames; default 1)")
    p.add_argument("--success-classifier", type=Path, default=None,
                   help="with --success classifier: use this classifier (default: trained once into the cache)")
    p.add_argument("--artifact", type=Path, default=None, help="reuse this reward artifact (no recording/learning)")
    p.add_argument("--cache", type=Path, default=None, help="default bench/results/rl_sim_cache/<task>/seed<seed>")
    p.add_argument("--roi-reference", choices=("default", "variant"), default="default",
                   help="reference frame of the RoI spec the sim's episodes are relocated against: the default "
                        "variant's (the demos', default) or the trained variant's own seed-0 frame, as an operator "
                        "would re-annotate the boxes for a new camera or object; the reward artifact is reused as is")
    p.add_argument("--learn-options", default="", help="extra `flora learn` options when learning (quoted string)")
    p.add_argument("--image-size", type=int, default=224, help="camera side in pixels (the graph's 224)")
    p.add_argument("--max-episode-steps", type=int, default=None,
                   help="episode time limit (default: the task's, as the learner node takes it: box_open 100, "
                        "peg_insert 150, bulb_unscrew 300)")
    p.add_argument("--out", type=Path, default=None, help="JSON (default bench/results/rl_sim_<task>_<variant>.json)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--trace", type=Path, default=None,
                   help="write every frame (training and evaluation) as a JSON line: the action that led to it, "
                        "potential, stage, milestone, reward, the RoIs' carried centres and visibility, and the sim's "
                        "true progress and keypoints — to see what a policy does to the reward (an episode replays "
                        "from its seed and actions); with several rewards, <stem>_<reward>.jsonl")
    args = p.parse_args(argv)
    rewards = [r.strip() for r in args.rewards.split(",") if r.strip()]
    bad = [r for r in rewards if r not in REWARDS]
    if bad or not rewards:
        p.error(f"--rewards: unknown {bad} (known: {', '.join(REWARDS)})")
    args.rewards = rewards
    if args.max_episode_steps is None:
        args.max_episode_steps = episode_time_limit(args.task)
    for name in ("env_steps", "eval_episodes", "max_episode_steps", "success_frames"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.eval_every < 0 or args.curve_episodes < 0:
        p.error("--eval-every and --curve-episodes must be >= 0")
    return args


def rl_config(args: argparse.Namespace) -> RLPDConfig:
    overrides: dict[str, Any] = {"seed": args.seed}
    if args.utd is not None:
        overrides["utd_ratio"] = args.utd
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    import yaml

    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE")
        overrides[name.strip()] = yaml.safe_load(value)
    return RLPDConfig.from_dict({**RLPDConfig().to_dict(), **overrides})


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    started = time.monotonic()
    cache = args.cache or RESULTS / "rl_sim_cache" / args.task / f"seed{args.seed}"
    artifact_path, roi_path, bags = prepare(args.task, args.artifact, cache, args.seed,
                                            learn_options=args.learn_options.split())
    artifact = RewardArtifact.load(artifact_path)
    config = rl_config(args)
    if abs(artifact.gamma - config.gamma) > 1e-12:
        raise ValueError(f"the artifact's γ {artifact.gamma} differs from RLPD's γ {config.gamma}: invariance is lost")
    roi_names = list(artifact.roi_spec["names"])
    records = read_demo_bags(bags, artifact, args.task, str(roi_path), roi_names, TRANSLATION_SCALE, ROTATION_SCALE,
                             args.task == "bulb_unscrew")
    classifier = None
    classifier_path = args.success_classifier or cache / "success_classifier.pt"
    records_for = {kind: records for kind in args.rewards}
    if args.success == "classifier":
        classifier = success_classifier(classifier_path, bags, args.seed)
        by_final: dict[int | None, list[DemoRecord | None]] = {}  # kinds that cut the demos alike share it
        for kind in args.rewards:
            confirm = args.confirm_success and kind == "flora"
            final = artifact.num_milestones - 1 if confirm else None
            if final in by_final:
                records_for[kind] = [c for c in by_final[final] if c is not None]
                continue
            classified = by_final[final] = [as_classified(r, classifier, final, args.success_frames) for r in records]
            for r, c in zip(records, classified, strict=True):
                declared = "on its first frame: left out" if c is None else (
                    f"at frame {len(c.successes) - 1}" if c.terminated else "never")
                recorded = np.flatnonzero(r.successes)
                print(f"rl_sim: {kind}: {r.bag.name}: recorded success at frame "
                      f"{int(recorded[0]) if len(recorded) else '-'}, the classifier declares it {declared}"
                      f"{' (confirmed by the last stage)' if confirm else ''}", flush=True)
            records_for[kind] = [c for c in classified if c is not None]
            if not records_for[kind]:
                raise RuntimeError("the success classifier declares success on the first frame of every demo")
    print(f"rl_sim: {args.task}/{args.variant}, artifact {artifact_path}, {len(records)} demos "
          f"({sum(len(r.actions) for r in records)} transitions), UTD {config.utd_ratio}, batch {config.batch_size}, "
          f"{config.num_critics} critics (TD target: min of {config.critic_subset}), "
          f"rewards {', '.join(args.rewards)}", flush=True)
    if args.roi_reference == "variant" and args.variant != "default":
        roi_path = cached_roi_spec(args.task, args.variant, cache)
    roi_spec = RoiSpec.load(roi_path)
    suffix = (("" if args.success == "sim" else f"_{args.success}") + ("_confirmed" if args.confirm_success else "")
              + (f"_frames{args.success_frames}" if args.success_frames > 1 else ""))
    out = args.out or RESULTS / f"rl_sim_{args.task}_{args.variant}{suffix}.json"
    header = {
        "task": args.task, "variant": args.variant, "env_steps": args.env_steps, "utd_ratio": config.utd_ratio,
        "seed": args.seed, "eval_seeds": [EVAL_SEED_BASE + args.seed * 1000 + i for i in range(args.eval_episodes)],
        "curve_episodes": args.curve_episodes or args.eval_episodes, "eval_every": args.eval_every,
        "artifact": str(artifact_path), "roi_spec": str(roi_path), "demo_bags": [str(b) for b in bags],
        "roi_reference": args.roi_reference, "rl_config": config.to_dict(), "image_size": args.image_size,
        "max_episode_steps": args.max_episode_steps, "success": args.success, "confirm_success": args.confirm_success,
        "success_frames": args.success_frames,
        "success_classifier": None if classifier is None else {"path": str(classifier_path),
                                                               "report": classifier.report},
        "dense_reward": "PBRS-MS with the artifact's shaping over phi = ground-truth progress * phi_max, + success",
        "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
    }
    results: list[RunResult] = []

    def write(running: RunResult | None = None) -> Path:
        done = [*results, running] if running is not None else results
        png = plot(done, out.with_suffix(".png"), f"RLPD on {args.task}/{args.variant}: "
                   f"{args.env_steps} env steps, UTD {config.utd_ratio}, R from the {args.success}")
        payload = {**header, "partial": running is not None, "wall_s": round(time.monotonic() - started, 1),
                   "plot": str(png), "results": {r.reward: _result_dict(r) for r in done}}
        write_json(out, payload)
        return png

    for kind in args.rewards:
        results.append(train(kind, records_for[kind], artifact, roi_spec, args, config, on_point=write,
                             classifier=classifier))
        write()

    print(f"\n{args.task}/{args.variant}: {args.env_steps} env steps, UTD {config.utd_ratio}, "
          f"{args.eval_episodes} evaluation episodes (deterministic, seeds from {EVAL_SEED_BASE + args.seed * 1000})")
    print(f"{'reward':>7}  {'success':>9}  {'curve (env steps: successes)':<44}  {'train min':>9}  "
          f"{'steps/s':>7}  {'updates':>8}")
    for r in results:
        curve = ", ".join(f"{p['env_steps']}: {p['successes']}/{p['episodes']}" for p in r.curve)
        print(f"{r.reward:>7}  {r.final['successes']:>4}/{r.final['episodes']:<4}  {curve:<44}  "
              f"{r.train_wall_s / 60:>9.1f}  {r.final['env_steps'] / max(r.train_wall_s, 1e-9):>7.2f}  "
              f"{r.critic_updates:>8}")
    print(f"wrote {out} and {out.with_suffix('.png')} ({(time.monotonic() - started) / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
