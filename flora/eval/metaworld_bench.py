"""The paper's Table I protocol (section VI-A) on Meta-World v3: ``flora bench metaworld``.

Per task (a spec file in ``flora/eval/metaworld_tasks/<task>.yaml``; nothing else is per task):

* **D_demo**: 5 scripted-policy demos from seeds ``demo_seed…`` (variant ``id``), each cut at its
  first success frame (an episode ends on success, as in the project's own sims); the reward is
  learned from them with ``flora learn``'s pipeline (symbolic proposer, heuristic labels, no LLM).
* per variant (``id``, ``position``, ``viewpoint``, ``object``; the reward is learned on ``id``
  only), from seeds ``test_seed…`` never used for demos:
  **D_test** 10 successful scripted trajectories (a seed whose scripted run fails is skipped),
  **D_PS** 10 scripted trajectories with Gaussian action noise, σ spread evenly over
  ``noise_range`` across the 10 (a spectrum from near-success to failure), **D_random** 10
  uniform-random-action trajectories.

Every trajectory runs ``horizon`` (200) env steps, whatever happens (Meta-World never terminates;
it truncates at 500); a frame is rendered every ``stride`` (2) steps, frame 0 after reset, so a
trajectory has ``horizon / stride + 1`` frames. Renders: :mod:`flora.sim.metaworld_env`.

Definitions (written into the JSON too):

* **process alignment**: per D_test trajectory, Spearman ρ of the model's per-frame value against
  time over frames 0 … first success (the episode as it would end), mean over D_test;
* **model return** of a trajectory = the sum over its frames (all, to the horizon) of the model's
  per-frame value (potential / progress); **reference return** = Meta-World's dense return, the
  sum of the env's reward over all ``horizon`` steps;
* **reward rank**: ρ over the 30 mixed trajectories (D_test + D_PS + D_random) between model
  return and reference return;
* **reward difference** (:func:`flora.eval.metrics.reward_difference`): model returns min-max
  normalised over the 30, mean over successful minus mean over failed trajectories; success =
  Meta-World's ``info['success']`` at any step.

Models, all scored from the same cached frames and flows:

* ``flora``: the learned symbolic artifact, per-frame potential from :class:`flora.reward.EpisodePotential`;
* ``neural``: the "− Symbolic Function" ablation, :class:`flora.learning.neural_potential.NeuralPotential`
  trained on the same demo flows and labels;
* ``pixel``: our own stand-in for the LIV-FT / VLC family (:mod:`flora.eval.pixel_regressor`, a
  small CNN regressing t/T from the demos' frames) — not the published models;
* ``dense``: Meta-World's dense reward itself (per frame: the reward of the step that produced it),
  the reference ceiling.

Flows: the Flow-Generator with the RoI spec made from the ``id`` variant's seed-0 first frame
(boxes and labels from the scene's segmentation); where relocation fails on an episode, the
variant's own reference spec is tried, then boxes read off the segmentation of that episode's
first frame (an oracle; counted per variant in the JSON as ``relocation``).

Writing a spec for a new task: ``rois: [gripper, object, target]`` (the scene's RoIs) and the
ordered subtasks, each description naming the RoIs that subtask is about — the symbolic proposer
takes the RoIs a subtask mentions as that stage's candidates, so a reaching subtask names the
gripper and the object only (naming the static target there invited gripper–target features).

Caching (``cache_dir``, default ``bench/results/metaworld_cache``): every trajectory's frames
(RGB, depth in 0.1 mm units), rewards and success in one ``.npz``, its flow in another, the learned
artifact per task; a rerun only computes what is missing.
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flora.eval.flow_cache import flow_fingerprint, load_demo_npz, save_demo_npz
from flora.eval.metrics import process_alignment, reward_difference, reward_rank
from flora.eval.results import plain, write_json
from flora.learning.config import LearnConfig
from flora.learning.dataset import DatasetError, Demo
from flora.learning.task_spec import TaskSpec

__all__ = ["PAPER", "BenchConfig", "Trajectory", "load_task", "main_run", "markdown_table", "run"]

VARIANTS = ("id", "position", "viewpoint", "object")
TASKS = ("button-press-topdown", "drawer-open", "lever-pull", "peg-insert-side")
MODELS = ("flora", "neural", "pixel", "dense")
MODEL_LABELS = {"flora": "FLORA (ours)", "neural": "− Symbolic (neural potential, ours)",
                "pixel": "pixel progress CNN (ours; LIV-FT/VLC stand-in)", "dense": "Meta-World dense (ceiling)"}
METRICS = ("process_alignment", "reward_rank", "reward_difference")
# Table I of the paper (quoted, not measured here): variant -> metric -> model -> value.
PAPER: dict[str, dict[str, dict[str, float]]] = {
    "id": {"process_alignment": {"LIV": -0.13, "LIV-FT": 0.78, "VLC": 0.86, "ReWiND-CT": 0.89, "FLORA": 0.97},
           "reward_rank": {"LIV": -0.03, "LIV-FT": 0.42, "VLC": 0.01, "ReWiND-CT": 0.53, "FLORA": 0.80},
           "reward_difference": {"LIV": -0.01, "LIV-FT": 0.27, "VLC": 0.03, "ReWiND-CT": 0.16, "FLORA": 0.80}},
    "position": {"process_alignment": {"LIV": 0.13, "LIV-FT": 0.55, "VLC": 0.65, "ReWiND-CT": 0.61, "FLORA": 0.85},
                 "reward_rank": {"LIV": -0.08, "LIV-FT": 0.39, "VLC": 0.07, "ReWiND-CT": 0.40, "FLORA": 0.57},
                 "reward_difference": {"LIV": -0.01, "LIV-FT": 0.17, "VLC": 0.10, "ReWiND-CT": 0.03, "FLORA": 0.46}},
    "viewpoint": {"process_alignment": {"LIV": 0.08, "LIV-FT": 0.69, "VLC": 0.75, "ReWiND-CT": 0.65, "FLORA": 0.88},
                  "reward_rank": {"LIV": 0.07, "LIV-FT": 0.38, "VLC": 0.10, "ReWiND-CT": 0.41, "FLORA": 0.67},
                  "reward_difference": {"LIV": 0.01, "LIV-FT": 0.12, "VLC": 0.08, "ReWiND-CT": 0.03, "FLORA": 0.46}},
    "object": {"process_alignment": {"LIV": 0.04, "LIV-FT": 0.67, "VLC": 0.61, "ReWiND-CT": 0.67, "FLORA": 0.81},
               "reward_rank": {"LIV": 0.02, "LIV-FT": 0.39, "VLC": 0.04, "ReWiND-CT": 0.45, "FLORA": 0.53},
               "reward_difference": {"LIV": 0.00, "LIV-FT": 0.16, "VLC": 0.02, "ReWiND-CT": 0.04, "FLORA": 0.32}},
}
DEFINITIONS = {
    "process_alignment": "per D_test trajectory, Spearman rho of the per-frame value vs time over frames 0..first "
                         "success; mean over D_test",
    "model_return": "sum over all frames (to the fixed horizon) of the model's per-frame value",
    "reference_return": "Meta-World's dense return: sum of env rewards over all horizon steps",
    "reward_rank": "Spearman rho over the 30 mixed trajectories between model return and reference return",
    "reward_difference": "model returns min-max normalised over the 30; mean over successful minus mean over failed; "
                         "success = info['success'] at any step",
}
POSITION_CANDIDATES = (0.4, -0.4, 0.3, -0.3, 0.25, -0.25, 0.2, -0.2, 0.15, -0.15, 0.1, -0.1, 0.05, -0.05)


@dataclass(frozen=True)
class BenchConfig:
    """What one ``flora bench metaworld`` run does; each field is a CLI option."""

    tasks: tuple[str, ...] = TASKS
    variants: tuple[str, ...] = VARIANTS
    models: tuple[str, ...] = MODELS
    image_size: int = 160  # square RGB-D frames, pixels
    horizon: int = 200  # env steps of every trajectory (Meta-World's scripted runs succeed in ~60-130)
    stride: int = 2  # render every n-th step
    demos: int = 5
    per_set: int = 10  # trajectories in each of D_test, D_PS, D_random
    demo_seed: int = 0
    test_seed: int = 100  # first seed of the test sets (demos use demo_seed…demo_seed+2·demos)
    noise_range: tuple[float, float] = (0.5, 2.0)  # σ of D_PS's action noise, spread over the set
    position_min_success: float = 0.8  # share of calibration seeds the scripted policy must solve at the shift
    calibration_seeds: int = 5
    learn: LearnConfig = field(default_factory=LearnConfig)
    neural_steps: int = 300
    pixel_epochs: int = 60
    seed: int = 0  # seed of learning (split, proposer, BO, networks)
    cache_dir: Path = Path("bench/results/metaworld_cache")
    plot_task: str = "lever-pull"  # per-variant reward curves (success / partial / random), as the paper's figure
    relearn: bool = False  # learn again over a cached artifact: its name knows the flows, not the learner's code

    def __post_init__(self) -> None:
        for v in self.variants:
            if v not in VARIANTS:
                raise ValueError(f"unknown variant {v!r}; known: {', '.join(VARIANTS)}")
        for m in self.models:
            if m not in MODELS:
                raise ValueError(f"unknown model {m!r}; known: {', '.join(MODELS)}")
        if self.horizon < 2 * self.stride or self.stride < 1:
            raise ValueError(f"need stride >= 1 and horizon >= 2*stride; got {self.horizon}, {self.stride}")
        if self.demos < 3:
            raise ValueError("need at least 3 demos (flora learn's 60/40 split)")
        if self.per_set < 2:
            raise ValueError("need at least 2 trajectories per set")

    @staticmethod
    def quick(tasks: Sequence[str] = ("lever-pull",), cache_dir: Path | None = None) -> BenchConfig:
        """One task, ``id`` only, fewer and shorter trajectories, a small learning budget (CI)."""
        return BenchConfig(tasks=(tasks[0],), variants=("id",), image_size=128, horizon=120, stride=3, demos=4,
                           per_set=3, learn=LearnConfig(iterations=1, candidates=3, bo_budget=4), neural_steps=40,
                           pixel_epochs=8, calibration_seeds=2,
                           cache_dir=cache_dir or Path("bench/results/metaworld_cache_quick"))


# --- task specs ------------------------------------------------------------------------------------
def spec_path(task: str) -> Path:
    return Path(str(resources.files("flora.eval") / "metaworld_tasks" / f"{task}.yaml"))


def load_task(task_or_path: str) -> tuple[TaskSpec, dict[str, list[str]]]:
    """The task spec (a shipped name or a YAML path) and its optional ``scene`` body overrides."""
    path = Path(task_or_path) if task_or_path.endswith((".yaml", ".yml")) else spec_path(task_or_path)
    if not path.is_file():
        shipped = sorted(p.stem for p in spec_path("x").parent.glob("*.yaml"))
        raise ValueError(f"no Meta-World task spec {task_or_path!r} (looked for {path}); shipped: {', '.join(shipped)}"
                         "; write one with task, description, rois [gripper, object, target], subtasks")
    spec = TaskSpec.load(path)
    if set(spec.rois) != {"gripper", "object", "target"}:
        raise ValueError(f"{path}: Meta-World specs use the scene's RoIs [gripper, object, target], got {spec.rois}")
    raw = yaml.safe_load(path.read_text()) or {}
    scene = raw.get("scene") or {}
    if not isinstance(scene, dict):
        raise ValueError(f"{path}: scene must map RoI names to lists of body names")
    return spec, {str(k): [str(b) for b in v] for k, v in scene.items()}


# --- trajectories ----------------------------------------------------------------------------------
@dataclass
class Trajectory:
    """One rollout: frames every ``stride`` steps, Meta-World's reward and success at every step."""

    task: str
    variant: str
    kind: str  # "demo", "success", "partial", "random"
    seed: int
    rgb: np.ndarray  # (F, H, W, 3) uint8
    depth: np.ndarray  # (F, H, W) float32 metres (0 = no reading)
    rewards: np.ndarray  # (horizon,) dense reward of each step
    success: np.ndarray  # (horizon,) info['success'] of each step
    frame_steps: np.ndarray  # (F,) steps taken before each frame (0, stride, 2·stride, …)
    masks0: np.ndarray  # (3, H, W) bool RoI masks (gripper, object, target) of frame 0 — oracle fallback only
    intrinsics: dict[str, float]
    noise: float = 0.0
    rand_vec: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def name(self) -> str:
        return f"{self.task}_{self.variant}_{self.kind}_seed{self.seed:04d}"

    @property
    def succeeded(self) -> bool:
        return bool(self.success.any())

    @property
    def frame_success(self) -> np.ndarray:
        """(F,) success by the step each frame shows (the steps are 1-based: frame k follows step frame_steps[k])."""
        return np.array([bool(self.success[s - 1]) if s > 0 else False for s in self.frame_steps])

    @property
    def first_success_frame(self) -> int | None:
        hits = np.flatnonzero(self.frame_success)
        return int(hits[0]) if len(hits) else None

    def frame_rewards(self) -> np.ndarray:
        """(F,) the dense reward of the step that produced each frame (frame 0: the first step's)."""
        return np.array([self.rewards[max(s - 1, 0)] for s in self.frame_steps])

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part.npz")
        depth = np.clip(np.nan_to_num(self.depth, nan=0.0) * 1e4, 0, 65535).astype(np.uint16)
        np.savez_compressed(tmp, rgb=self.rgb, depth=depth, rewards=self.rewards, success=self.success,
                            frame_steps=self.frame_steps, masks0=self.masks0, noise=self.noise, rand_vec=self.rand_vec,
                            intrinsics=json.dumps(self.intrinsics))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path, task: str, variant: str, kind: str, seed: int) -> Trajectory:
        z = np.load(path, allow_pickle=False)
        depth = z["depth"].astype(np.float32) * 1e-4
        return cls(task, variant, kind, seed, z["rgb"], depth, z["rewards"], z["success"], z["frame_steps"],
                   z["masks0"], json.loads(str(z["intrinsics"])), float(z["noise"]), z["rand_vec"])


def rollout(scene: Any, task: str, variant: str, kind: str, seed: int, horizon: int, stride: int,
            noise: float = 0.0) -> Trajectory:
    """Run one policy ``kind`` (demo/success: scripted; partial: noisy; random) for ``horizon`` steps."""
    from flora.sim.metaworld_env import ROI_NAMES, make_policy

    policy = make_policy(task, {"demo": "scripted", "success": "scripted", "partial": "noisy",
                                "random": "random"}[kind], noise=noise)
    rng = np.random.default_rng(10_000 + seed)
    obs = scene.reset(seed)
    masks = scene.roi_masks()
    rgbs, depths, steps = [], [], []
    rgb, depth = scene.render()
    rgbs.append(rgb)
    depths.append(depth)
    steps.append(0)
    rewards = np.zeros(horizon)
    success = np.zeros(horizon, dtype=bool)
    for t in range(horizon):
        obs, rewards[t], success[t] = scene.step(policy(obs, rng))
        if (t + 1) % stride == 0:
            rgb, depth = scene.render()
            rgbs.append(rgb)
            depths.append(depth)
            steps.append(t + 1)
    return Trajectory(task, variant, kind, seed, np.stack(rgbs), np.stack(depths), rewards, success,
                      np.array(steps, dtype=np.int64), np.stack([masks[n] for n in ROI_NAMES]),
                      dict(scene.intrinsics), noise, np.asarray(scene.rand_vec, dtype=np.float64))


# --- RoI specs and flows ---------------------------------------------------------------------------
def roi_spec_from_scene(scene: Any, seed: int) -> Any:
    """The RoI spec of a scene from the first frame of ``seed``: boxes and labels from segmentation.

    The ``target`` is the scene's static part, so the spec declares it fixed (``RoiSpec.fixed``).
    Frame: origin on the top of the static ``target``; x toward the ``object`` when it stands at
    least 5 cm from the target's centre in the table plane, else toward the gripper (a button on its
    box, seen from above, gives no direction). Where the object hangs on the target (a drawer in its
    case) it is relocated with the target's transform when its own features fail (``moves_with``).
    """
    from flora.flow.camera import clean_depth
    from flora.flow.roi import RoiSpec
    from flora.flow.sim_support import boxes_from_masks
    from flora.sim.metaworld_env import ROI_NAMES

    scene.reset(seed)
    rgb, depth = scene.render()
    masks = scene.roi_masks()
    boxes = boxes_from_masks(masks)
    labels = np.zeros(rgb.shape[:2], dtype=np.uint8)
    for i in sorted(range(len(ROI_NAMES)), key=lambda k: -int(masks[ROI_NAMES[k]].sum())):
        labels[masks[ROI_NAMES[i]]] = i + 1
    far = np.linalg.norm(scene.body_xy("object") - scene.body_xy("target")) >= 0.05
    x_toward = "object:top" if far else "gripper:bottom"
    return RoiSpec.make(rgb, {n: boxes[n] for n in ROI_NAMES}, origin="target:top", x_toward=x_toward,
                        task=scene.task, moves_with={"object": "target"} if scene.rois.object_on_target else None,
                        depth=clean_depth(depth, 0.05, 10.0), labels=labels, fixed=("target",),
                        notes=f"Meta-World {scene.task}/{scene.variant.name} seed {seed}; RoIs from the scene "
                              f"({scene.rois.names}); x toward {x_toward}")


def in_view(mask: np.ndarray, min_pixels: int = 12, border: int = 2) -> bool:
    """Whether an RoI is wholly in the image: enough pixels and none at the border."""
    inner = np.zeros_like(mask)
    inner[border:-border, border:-border] = True
    return int(mask.sum()) >= min_pixels and not (mask & ~inner).any()


class MaskRelocator:
    """Boxes and masks read off the episode's own first-frame segmentation (the oracle fallback)."""

    def __init__(self, masks: np.ndarray) -> None:
        from flora.sim.metaworld_env import ROI_NAMES

        self.masks = dict(zip(ROI_NAMES, masks, strict=True))

    def relocate(self, spec: Any, rgb: np.ndarray, valid: np.ndarray | None = None) -> dict[str, Any]:
        from flora.flow.relocate import RoiLocation
        from flora.flow.sim_support import boxes_from_masks

        boxes = boxes_from_masks(self.masks)
        return {n: RoiLocation(n, boxes[n], 1.0, "ground_truth", None, mask=self.masks[n]) for n in spec.names}


def flow_demo(traj: Trajectory, spec: TaskSpec, roi_spec: Any, relocator: Any = None) -> Demo:
    """The Flow-Generator over a trajectory's frames (raises DatasetError naming it when it cannot start)."""
    from flora.flow.generator import FlowGenerator
    from flora.learning.dataset import _generate_flows

    stamps = (traj.frame_steps * 50_000_000).astype(np.int64)  # 20 Hz of env steps, for the speed gates
    gen = FlowGenerator(roi_spec, relocator=relocator)
    kept, flows = _generate_flows(Path(traj.name), dict(zip(stamps, traj.rgb, strict=True)),
                                  dict(zip(stamps, traj.depth, strict=True)), traj.intrinsics, gen)
    if len(flows) != len(stamps):
        raise DatasetError(f"{traj.name}: {len(stamps) - len(flows)} frames gave no flow")
    return Demo(bag=Path(traj.name), flows=tuple(flows), successes=traj.frame_success, stamps_ns=kept,
                flow_source="generator", metadata={"task": traj.task, "variant": traj.variant, "seed": str(traj.seed)})


def cut_at_success(demo: Demo) -> Demo:
    """The demo up to and including its first success frame (an episode that ends on success)."""
    first = demo.first_success
    if first is None:
        return demo
    n = first + 1
    return replace(demo, flows=demo.flows[:n], successes=demo.successes[:n], stamps_ns=demo.stamps_ns[:n])


class _Task:
    """Per-task state of a run: scenes, RoI specs and the cache paths."""

    def __init__(self, task: str, cfg: BenchConfig, say: Callable[[str], None]) -> None:
        self.task = task
        self.cfg = cfg
        self.say = say
        self.spec, self.overrides = load_task(task)
        self.root = cfg.cache_dir / f"{task}_{cfg.image_size}_h{cfg.horizon}s{cfg.stride}"
        self.scenes: dict[str, Any] = {}
        self.roi_specs: dict[str, Any] = {}
        self.shift: float | None = None
        self.calibration: dict[str, Any] = {}

    def scene(self, variant: str) -> Any:
        from flora.sim.metaworld_env import MetaWorldScene
        from flora.sim.metaworld_env import variant as make_variant

        if variant not in self.scenes:
            v = make_variant(variant, self.position_shift() if variant == "position" else None)
            self.scenes[variant] = MetaWorldScene(self.task, v, self.cfg.image_size, overrides=self.overrides)
        return self.scenes[variant]

    def position_shift(self) -> float:
        """The largest x shift (up to 40 cm, either way) at which the scripted policy still succeeds
        on ``position_min_success`` of the calibration seeds and every RoI stays in view (cached)."""
        if self.shift is not None:
            return self.shift
        path = self.root / "position_shift_v2.json"
        if path.is_file():
            data = json.loads(path.read_text())
            self.shift, self.calibration = float(data["shift"]), data
            return self.shift
        from flora.sim.metaworld_env import MetaWorldScene, make_policy
        from flora.sim.metaworld_env import variant as make_variant

        tried = []
        chosen = 0.0
        for dx in POSITION_CANDIDATES:
            scene = MetaWorldScene(self.task, make_variant("position", dx), self.cfg.image_size,
                                   overrides=self.overrides)
            try:
                wins, visible = 0, True
                for i in range(self.cfg.calibration_seeds):
                    seed = self.cfg.test_seed + 5000 + i
                    obs = scene.reset(seed)
                    visible &= all(in_view(m) for m in scene.roi_masks().values())
                    policy, rng = make_policy(self.task, "scripted"), np.random.default_rng(seed)
                    ok = False
                    for _ in range(self.cfg.horizon):
                        obs, _, s = scene.step(policy(obs, rng))
                        ok |= s
                    wins += ok
            finally:
                scene.close()
            rate = wins / self.cfg.calibration_seeds
            tried.append({"shift_x": dx, "scripted_success": rate, "visible": bool(visible)})
            if rate >= self.cfg.position_min_success and visible:
                chosen = dx
                break
        self.shift = chosen
        self.calibration = {"shift": chosen, "tried": tried, "rule": "largest |dx| in POSITION_CANDIDATES with "
                            "scripted success >= position_min_success and every RoI wholly in view at t=0 "
                            "(>= 12 px, none within 2 px of the image border)"}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.calibration, indent=1))
        self.say(f"{self.task}: position shift {chosen:+.2f} m in x ({tried})")
        return chosen

    def roi_spec(self, variant: str) -> Any:
        if variant not in self.roi_specs:
            self.roi_specs[variant] = roi_spec_from_scene(self.scene(variant), self.cfg.demo_seed)
        return self.roi_specs[variant]

    def folder(self, variant: str) -> Path:
        """Cache folder of a variant's trajectories (the position variant's names its shift)."""
        return self.root / (f"position{self.position_shift():+.2f}" if variant == "position" else variant)

    def trajectory(self, variant: str, kind: str, seed: int, noise: float = 0.0) -> Trajectory:
        path = self.folder(variant) / f"{kind}_seed{seed:04d}.npz"
        if path.is_file():
            return Trajectory.load(path, self.task, variant, kind, seed)
        traj = rollout(self.scene(variant), self.task, variant, kind, seed, self.cfg.horizon, self.cfg.stride, noise)
        traj.save(path)
        return traj

    def flows(self, traj: Trajectory, demo: bool = False) -> tuple[Demo, str]:
        """The trajectory's flow and how its RoIs were found (cached); demos use the ``id`` spec only."""
        path = self.folder(traj.variant) / f"{traj.kind}_seed{traj.seed:04d}.flow.npz"
        loaded = load_demo_npz(path)  # None when missing or made by another generator version
        if loaded is not None:
            return loaded
        errors = []
        tries = [("id spec", lambda: flow_demo(traj, self.spec, self.roi_spec("id")))]
        if not demo:
            if traj.variant != "id":
                tries.append(("variant spec", lambda: flow_demo(traj, self.spec, self.roi_spec(traj.variant))))
            tries.append(("ground truth", lambda: flow_demo(traj, self.spec, self.roi_spec("id"),
                                                            MaskRelocator(traj.masks0))))
        for label, make in tries:
            try:
                result = make()
            except DatasetError as exc:
                errors.append(f"{label}: {exc}")
                continue
            save_demo_npz(result, label, path)
            return result, label
        raise DatasetError("; ".join(errors))

    def close(self) -> None:
        for s in self.scenes.values():
            s.close()
        self.scenes.clear()


# --- models ----------------------------------------------------------------------------------------
class FloraModel:
    """The learned artifact's per-frame potential (what the potential node computes online)."""

    def __init__(self, artifact: Any) -> None:
        self.artifact = artifact

    def values(self, demo: Demo, traj: Trajectory) -> np.ndarray:
        from flora.reward import EpisodePotential

        pot = EpisodePotential(self.artifact)
        out = [pot.start(demo.flows[0]).potential]
        out += [pot(f).potential for f in demo.flows[1:]]
        return np.asarray(out, dtype=np.float64)


class NeuralModel:
    def __init__(self, model: Any) -> None:
        self.model = model

    def values(self, demo: Demo, traj: Trajectory) -> np.ndarray:
        return self.model.predict(list(demo.flows))[0]


class PixelModel:
    def __init__(self, model: Any) -> None:
        self.model = model

    def values(self, demo: Demo | None, traj: Trajectory) -> np.ndarray:
        return self.model.predict(traj.rgb)


class DenseModel:
    def values(self, demo: Demo | None, traj: Trajectory) -> np.ndarray:
        return traj.frame_rewards()


def learn_models(t: _Task, demos: list[Demo], demo_trajs: list[Trajectory], cfg: BenchConfig,
                 say: Callable[[str], None]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every model of ``cfg.models`` from the demos; returns the models and what learning produced."""
    from flora.artifact import RewardArtifact
    from flora.learning.dataset import DemoSet
    from flora.learning.labels import make_labels
    from flora.learning.pipeline import learn

    info: dict[str, Any] = {}
    models: dict[str, Any] = {}
    lc = replace(cfg.learn, seed=cfg.seed)
    digest = hashlib.sha1(json.dumps([t.spec.description, t.spec.rois, [(x.name, x.description)
                                      for x in t.spec.subtasks]]).encode()).hexdigest()[:8]
    # A new spec wording is a new artifact, and so are flows from another generator (the demos' flows
    # are remade then, and an artifact learned on the old ones would be scored on the new).
    path = t.root / (f"reward_{lc.labels}_seed{cfg.seed}_i{lc.iterations}c{lc.candidates}b{lc.bo_budget}"
                     f"_spec{digest}_flow{flow_fingerprint()[:8]}.yaml")
    t0 = time.perf_counter()
    if path.is_file() and not cfg.relearn:
        artifact = RewardArtifact.load(path)
    else:
        learned = learn([], t.spec, lc, progress=False, log=lambda m: say(f"  learn: {m}"), demo_set=DemoSet(demos))
        artifact = learned.artifact
        artifact.save(path)
    info["flora"] = {"artifact": str(path), "program": artifact.program.source, "theta": dict(artifact.theta),
                     "description": artifact.program.description, "scores": artifact.scores,
                     "learning_seconds": float(artifact.provenance.get("learning_seconds", time.perf_counter() - t0))}
    models["flora"] = FloraModel(artifact)
    if "neural" in cfg.models:
        from flora.learning.neural_potential import NeuralPotential, NeuralPotentialConfig

        t1 = time.perf_counter()
        labels = make_labels(lc.labels, demos, t.spec, seed=cfg.seed)
        net = NeuralPotential(t.spec.rois, t.spec.num_stages,
                              NeuralPotentialConfig(steps=cfg.neural_steps, gamma=lc.gamma, seed=cfg.seed))
        net.fit([list(d.flows) for d in demos], labels)
        info["neural"] = {"steps": cfg.neural_steps, "loss_first": net.history[0]["loss"] if net.history else None,
                          "loss_last": net.history[-1]["loss"] if net.history else None,
                          "seconds": time.perf_counter() - t1, "trained_on": "all demos, heuristic labels"}
        models["neural"] = NeuralModel(net)
    if "pixel" in cfg.models:
        from flora.eval.pixel_regressor import PixelProgressConfig, PixelProgressRegressor

        t2 = time.perf_counter()
        reg = PixelProgressRegressor(PixelProgressConfig(epochs=cfg.pixel_epochs, seed=cfg.seed))
        # Frames up to each demo's first success, as the demos the other models learn from.
        reg.fit([tr.rgb[: d.length] for tr, d in zip(demo_trajs, demos, strict=True)])
        info["pixel"] = {"epochs": cfg.pixel_epochs, "loss_first": reg.history[0], "loss_last": reg.history[-1],
                         "seconds": time.perf_counter() - t2}
        models["pixel"] = PixelModel(reg)
    if "dense" in cfg.models:
        models["dense"] = DenseModel()
    return {m: models[m] for m in cfg.models if m in models}, info


# --- metrics ---------------------------------------------------------------------------------------
def variant_metrics(rows: list[dict[str, Any]], model: str) -> dict[str, float | None]:
    """Process alignment, reward rank and reward difference of one model over a variant's rows."""
    test = [r for r in rows if r["set"] == "success"]
    pa = [r[model]["process_alignment"] for r in test]
    ret = np.array([r[model]["return"] for r in rows])
    ref = np.array([r["dense_return"] for r in rows])
    flags = np.array([r["success"] for r in rows])
    both = 0 < flags.sum() < len(flags)
    return {"process_alignment": float(np.mean(pa)) if pa else None,
            "reward_rank": float(reward_rank(ret, ref)),
            "reward_difference": float(reward_difference(ret, flags)) if both else None}


def _row(traj: Trajectory, demo: Demo | None, method: str, models: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"set": traj.kind, "seed": traj.seed, "noise": traj.noise, "success": traj.succeeded,
                           "first_success_step": (int(np.flatnonzero(traj.success)[0]) + 1 if traj.succeeded
                                                  else None), "dense_return": float(traj.rewards.sum()),
                           "relocation": method, "rand_vec": [round(float(x), 4) for x in traj.rand_vec]}
    end = traj.first_success_frame
    for name, model in models.items():
        if demo is None and name in ("flora", "neural"):
            continue
        v = np.asarray(model.values(demo, traj), dtype=np.float64)
        upto = v[: end + 1] if end is not None else v
        row[name] = {"return": float(v.sum()), "process_alignment": float(process_alignment(upto)),
                     "values": [round(float(x), 4) for x in v]}
    return row


def run_task(task: str, cfg: BenchConfig, say: Callable[[str], None]) -> dict[str, Any]:
    t0 = time.perf_counter()
    t = _Task(task, cfg, say)
    out: dict[str, Any] = {"task": task, "spec": str(spec_path(task)) if not task.endswith(".yaml") else task,
                           "variants": {}}
    try:
        # D_demo: the first usable scripted seeds (a seed whose run fails or whose flow cannot start
        # with the task's RoI spec is replaced by the next, and reported).
        demos, demo_trajs, skipped = [], [], []
        seed = cfg.demo_seed
        while len(demos) < cfg.demos and seed < cfg.demo_seed + 2 * cfg.demos + 5:
            traj = t.trajectory("id", "demo", seed)
            seed += 1
            if not traj.succeeded:
                skipped.append(f"seed {seed - 1}: scripted run failed")
                continue
            try:
                demo, _ = t.flows(traj, demo=True)
            except DatasetError as exc:
                skipped.append(f"seed {seed - 1}: {exc}")
                continue
            demos.append(cut_at_success(demo))
            demo_trajs.append(traj)
        if len(demos) < 3:
            raise DatasetError(f"{task}: only {len(demos)} usable demos ({skipped})")
        tr = time.perf_counter()
        say(f"{task}: {len(demos)} demos ({sum(d.length for d in demos)} frames), skipped {skipped}, "
            f"{tr - t0:.0f} s")
        models, info = learn_models(t, demos, demo_trajs, cfg, say)
        out.update(demos=[d.name for d in demos], skipped_demos=skipped, learning=info,
                   roi_bodies={k: list(v) for k, v in t.scene("id").rois.names.items()},
                   learn_seconds=time.perf_counter() - tr)
        say(f"{task}: learned in {time.perf_counter() - tr:.0f} s: {info['flora']['description']}")
        for variant in cfg.variants:
            tv = time.perf_counter()
            rows: list[dict[str, Any]] = []
            failures: list[str] = []
            lo, hi = cfg.noise_range
            for kind in ("success", "partial", "random"):
                got, seed = 0, cfg.test_seed + {"success": 0, "partial": 1000, "random": 2000}[kind]
                limit = seed + 4 * cfg.per_set
                while got < cfg.per_set and seed < limit:
                    noise = lo + (hi - lo) * got / max(cfg.per_set - 1, 1) if kind == "partial" else 0.0
                    traj = t.trajectory(variant, kind, seed, noise)
                    seed += 1
                    if kind == "success" and not traj.succeeded:
                        continue  # D_test holds successful trajectories only
                    try:
                        demo, method = t.flows(traj)
                    except DatasetError as exc:
                        failures.append(str(exc))
                        demo, method = None, "none"
                    rows.append(_row(traj, demo, method, models))
                    got += 1
            scored = {m: variant_metrics([r for r in rows if m in r], m) for m in models}
            methods: dict[str, int] = {}
            for r in rows:
                methods[r["relocation"]] = methods.get(r["relocation"], 0) + 1
            entry = {"metrics": scored, "relocation": methods, "flow_failures": failures[:5],
                     "seconds": time.perf_counter() - tv, "trajectories": rows,
                     "sets": {k: sum(r["set"] == k for r in rows) for k in ("success", "partial", "random")},
                     "successful": int(sum(r["success"] for r in rows))}
            if variant == "position":
                entry["position_shift_x_m"] = t.position_shift()
                entry["position_calibration"] = t.calibration
            out["variants"][variant] = entry
            say(f"{task} {variant:9s} " + "  ".join(
                f"{m}: " + "/".join("—" if scored[m][k] is None else f"{scored[m][k]:.2f}" for k in METRICS)
                for m in models) + f"  relocation {methods}  {entry['seconds']:.0f} s")
    finally:
        t.close()
    out["seconds"] = time.perf_counter() - t0
    return out


# --- report ----------------------------------------------------------------------------------------
def averages(tasks: list[dict[str, Any]], variants: Sequence[str], models: Sequence[str]) -> dict[str, Any]:
    """variant -> metric -> model -> mean over the tasks that have the cell (with the count)."""
    out: dict[str, Any] = {}
    for v in variants:
        out[v] = {}
        for k in METRICS:
            out[v][k] = {}
            for m in models:
                vals = [t["variants"][v]["metrics"][m][k] for t in tasks
                        if v in t.get("variants", {}) and m in t["variants"][v]["metrics"]
                        and t["variants"][v]["metrics"][m][k] is not None]
                out[v][k][m] = {"mean": float(np.mean(vals)) if vals else None, "tasks": len(vals)}
    return out


def markdown_table(avg: dict[str, Any], models: Sequence[str]) -> str:
    """The paper's layout: metric rows per variant; quoted published columns, then ours (measured)."""
    quoted = ("LIV", "LIV-FT", "VLC", "ReWiND-CT", "FLORA")
    head = ["Metric"] + [f"{q} (paper, quoted)" for q in quoted] + [MODEL_LABELS[m] for m in models]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    titles = {"id": "Training task (ID)", "position": "Position OOD", "viewpoint": "Viewpoint OOD",
              "object": "Object OOD"}
    names = {"process_alignment": "Proc. Algn. ρ", "reward_rank": "Rew. Rank", "reward_difference": "Rew. Diff."}
    for v, metrics in avg.items():
        lines.append(f"| **{titles[v]}** |" + " |" * (len(head) - 1))
        for k in METRICS:
            cells = [f"{PAPER[v][k][q]:.2f}" for q in quoted]
            for m in models:
                c = metrics[k].get(m, {"mean": None})
                cells.append("—" if c["mean"] is None else f"{c['mean']:.2f}")
            lines.append(f"| {names[k]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def shortfalls(avg: dict[str, Any]) -> list[str]:
    """Cells where our FLORA average is below the paper's FLORA row."""
    out = []
    for v, metrics in avg.items():
        for k in METRICS:
            ours = metrics[k].get("flora", {}).get("mean")
            if ours is None or ours < PAPER[v][k]["FLORA"]:
                out.append(f"{v} {k}: ours {'—' if ours is None else f'{ours:.2f}'} < paper {PAPER[v][k]['FLORA']:.2f}")
    return out


def plot_curves(task_result: dict[str, Any], models: Sequence[str], path: Path) -> Path:
    """Per variant × model: the per-frame values of one successful, one partial and one random trajectory."""
    from flora.figures import pyplot, save_figure

    plt = pyplot()

    variants = list(task_result["variants"])
    fig, axes = plt.subplots(len(variants), len(models), figsize=(3.2 * len(models), 2.4 * len(variants)),
                             squeeze=False)
    colours = {"success": "tab:green", "partial": "tab:orange", "random": "tab:red"}
    for i, v in enumerate(variants):
        rows = task_result["variants"][v]["trajectories"]
        picks = {}
        for kind in ("success", "partial", "random"):
            cands = [r for r in rows if r["set"] == kind and all(m in r for m in models)]
            if kind == "partial":  # the partial run with the median dense return: neither best nor worst
                cands = sorted(cands, key=lambda r: r["dense_return"])[len(cands) // 2:]
            if cands:
                picks[kind] = cands[0]
        for j, m in enumerate(models):
            ax = axes[i][j]
            for kind, r in picks.items():
                ax.plot(r[m]["values"], color=colours[kind], label=f"{kind} (seed {r['seed']})")
            ax.set_title(f"{v}: {MODEL_LABELS[m]}", fontsize=7)
            ax.tick_params(labelsize=6)
            if i == len(variants) - 1:
                ax.set_xlabel("frame", fontsize=7)
            if i == 0 and j == 0:
                ax.legend(fontsize=6)
    return save_figure(fig, path, f"{task_result['task']}: per-frame reward (success / partial / random)",
                       title_size=9)


def run(cfg: BenchConfig, out: Path, say: Callable[[str], None] = print) -> dict[str, Any]:
    """The whole benchmark; writes ``out`` (JSON), ``out`` with ``.md`` (table) and the curve plots.

    The JSON is rewritten after every task, so a long run that is stopped keeps what it finished.
    """
    import torch

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    t0 = time.perf_counter()
    result: dict[str, Any] = {"config": plain(asdict(cfg)), "definitions": DEFINITIONS,
                              "paper_table_I_quoted": PAPER, "model_labels": MODEL_LABELS, "tasks": []}
    for task in cfg.tasks:
        try:
            result["tasks"].append(run_task(task, cfg, say))
        except (DatasetError, ValueError) as exc:
            say(f"{task}: failed: {exc}")
            result["tasks"].append({"task": task, "error": str(exc), "variants": {}})
        _write(result, cfg, out, t0)
    return result


def _write(result: dict[str, Any], cfg: BenchConfig, out: Path, t0: float) -> None:
    done = [t for t in result["tasks"] if "error" not in t]
    avg = averages(done, cfg.variants, cfg.models)
    result["average_over_tasks"] = avg
    result["tasks_averaged"] = [t["task"] for t in done]
    result["shortfalls_vs_paper_flora"] = shortfalls(avg)
    result["seconds"] = time.perf_counter() - t0
    table = markdown_table(avg, cfg.models)
    result["markdown"] = table
    plots = []
    for t in done:
        if t["task"] == cfg.plot_task or (len(done) == 1):
            plots.append(str(plot_curves(t, cfg.models, out.with_name(out.stem + f"_{t['task']}_curves.png"))))
    result["plots"] = plots
    write_json(out, result)
    title = f"# Meta-World reward quality (tasks averaged: {', '.join(result['tasks_averaged'])})"
    out.with_suffix(".md").write_text(f"{title}\n\n{table}\n")


def main_run(cfg: BenchConfig, out: Path) -> int:
    result = run(cfg, out)
    print(result["markdown"])
    print("\nbelow the paper's FLORA row:" if result["shortfalls_vs_paper_flora"] else "\nall cells at or above the "
          "paper's FLORA row", *result["shortfalls_vs_paper_flora"], sep="\n  ")
    print(f"wrote {out}, {out.with_suffix('.md')}" + "".join(f", {p}" for p in result["plots"]))
    return 0 if all("error" not in t for t in result["tasks"]) else 1
