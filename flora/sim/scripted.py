"""Scripted demonstrators: one state machine per task, planning over the true state.

These are oracles: they read ``info["ground_truth"]["state"]`` (privileged positions, joint
angles, the controller's commanded target), which no learned policy and no reward may read. They
produce the paper's three data sets:

* ``D_demo`` / ``D_test``: ``ScriptedPolicy(env)`` — succeeds on (nearly) every seed;
* ``D_PS`` (partial success): the same policy with ``noise`` (temporally correlated action noise,
  gripper included, so grasps slip and placements miss) and/or ``stop_at_stage`` (on reaching that
  stage the policy gives up: it moves off in a random direction for a few steps, still holding
  whatever it holds, then lets go and wanders); ``make_policy("partial", ...)`` combines the two;
* ``D_random``: ``RandomPolicy``, uniform actions.

A policy's ``stage`` is its own notion of the subtask it works on, an index into the task's
``stage_names``; it never decreases within an episode.

``python -m flora.sim.rates`` prints the scripted success rates per task and variant.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import numpy as np

from flora.sim.env import FrankaTaskEnv
from flora.sim.franka import TABLE_TOP


class Policy(abc.ABC):
    """Maps (observation, info) to an action of the env's action space."""

    @abc.abstractmethod
    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        """The next action; a new episode is recognised by ``info["step"] == 0``."""


class RandomPolicy(Policy):
    """Uniform random actions (the paper's ``D_random``)."""

    def __init__(self, env: FrankaTaskEnv, seed: int | None = None) -> None:
        self._dim = env.action_space.shape[0]
        self._rng = np.random.default_rng(seed)
        self.stage = 0

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=self._dim).astype(np.float32)


class ScriptedPolicy(Policy):
    """Base of the task state machines: turns metric motions into normalised, noisy actions.

    Subclasses implement ``_plan`` and keep ``self.phase`` (a name) and ``self.stage``.
    """

    task_name: ClassVar[str]

    def __init__(
        self, env: FrankaTaskEnv, noise: float = 0.0, stop_at_stage: int | None = None, seed: int | None = None
    ) -> None:
        if env.task.name != self.task_name:
            raise ValueError(f"{type(self).__name__} drives {self.task_name!r}, not {env.task.name!r}")
        if noise < 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        self.max_translation = env.config.limits.max_translation
        self.max_rotation = env.config.limits.max_rotation
        self.rotation = env.rotation
        self.noise = float(noise)
        self.stop_at_stage = stop_at_stage
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self) -> None:
        """Forget the episode (called automatically on an episode's first step)."""
        self.phase = self.initial_phase
        self.phase_steps = 0
        self.stage = 0
        self._ou = np.zeros(7)
        self._given_up_in: int | None = None
        self._memory: dict[str, Any] = {}

    initial_phase: ClassVar[str] = "approach"

    def act(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        if info["step"] == 0:
            self.reset()
        state = info["ground_truth"]["state"]
        if self._given_up_in is not None:
            delta_pos, delta_rot, gripper = self._drift(obs)
        else:
            phase = self.phase
            delta_pos, delta_rot, gripper = self._plan(obs, state)
            self.phase_steps = self.phase_steps + 1 if self.phase == phase else 0
            if self.stop_at_stage is not None and self.stage >= self.stop_at_stage:
                self._given_up_in = int(self.rng.integers(3, 10))
                heading = self.rng.uniform(0.0, 2.0 * np.pi)
                self._memory["drift"] = np.array([np.cos(heading), np.sin(heading), 0.5])
        action = np.zeros(7)
        action[:3] = np.asarray(delta_pos) / self.max_translation
        action[3:6] = (np.zeros(3) if delta_rot is None else np.asarray(delta_rot)) / self.max_rotation
        action[6] = gripper
        action = np.clip(action, -1.0, 1.0)
        if self.noise > 0:
            # Ornstein-Uhlenbeck noise: correlated over ~5 steps, so it moves the arm off its
            # path (white noise of the same size averages out in the servo lag).
            self._ou = 0.8 * self._ou + 0.6 * self.rng.standard_normal(7)
            action = np.clip(action + self.noise * self._ou, -1.0, 1.0)
        if not self.rotation:
            action = np.concatenate([action[:3], action[6:]])
        return action.astype(np.float32)

    def _drift(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray | None, float]:
        """After giving up: carry on holding whatever is held, off in a random direction (away from
        where it was going), then open the hand and wander off slowly."""
        if self._given_up_in > 0:
            self._given_up_in -= 1
            return 0.6 * self.max_translation * self._memory["drift"], None, self._memory.get("last_gripper", -1.0)
        wander = self.rng.normal(0.0, 0.3 * self.max_translation, size=3) + 0.004 * UP
        return wander, None, OPEN

    @abc.abstractmethod
    def _plan(self, obs: dict[str, np.ndarray], state: dict[str, Any]) -> tuple[np.ndarray, np.ndarray | None, float]:
        """(TCP target delta in metres, rotation delta in radians or None, gripper in [-1, 1])."""

    # --- helpers ----------------------------------------------------------------------------------
    def toward(self, state: dict[str, Any], goal: np.ndarray, speed: float = 1.0) -> np.ndarray:
        """The target delta that moves the commanded target toward ``goal`` at ``speed`` x max."""
        delta = np.asarray(goal, dtype=float) - state["tcp_target"]
        step = speed * self.max_translation
        norm = np.linalg.norm(delta)
        if norm > step:
            delta = delta * (step / norm)
        return delta

    def goto(self, phase: str) -> None:
        self.phase = phase

    def advance(self, stage: int) -> None:
        """Enter subtask ``stage`` (retries re-enter earlier phases; the stage never goes back)."""
        self.stage = max(self.stage, stage)

    def at(self, obs: dict[str, np.ndarray], goal: np.ndarray, tol: float) -> bool:
        """Whether the measured TCP is within ``tol`` metres of ``goal``."""
        return bool(np.linalg.norm(obs["ee_pos"] - goal) < tol)

    def grip(self, value: float) -> float:
        self._memory["last_gripper"] = value
        return value


OPEN, CLOSE = -1.0, 1.0  # gripper commands
UP = np.array([0.0, 0.0, 1.0])


class BoxOpenPolicy(ScriptedPolicy):
    """Above the bar, down around it, close, then follow the lid's arc about the hinge."""

    task_name = "box_open"
    hover = 0.08  # approach height above the bar
    grasp_dz = 0.006  # TCP a little above the bar axis keeps the fingertips off the lid

    def _plan(self, obs, state):
        bar = state["bar_center"]
        grasp = bar + self.grasp_dz * UP
        if self.phase == "approach":
            goal = grasp + self.hover * UP
            if self.at(obs, goal, 0.012):
                self.goto("descend")
            return self.toward(state, goal), None, self.grip(OPEN)
        if self.phase == "descend":
            if self.at(obs, grasp, 0.005) or self.phase_steps > 15:
                self.goto("close")
            return self.toward(state, grasp, 0.6), None, self.grip(OPEN)
        if self.phase == "close":
            if self.phase_steps >= 4 and obs["gripper_width"][0] < 2 * state["bar_radius"] + 0.006:
                self.goto("pull")
                self.advance(1)
            return self.toward(state, grasp, 0.5), None, self.grip(CLOSE)
        if self.phase == "pull":
            if state["lid_angle"] >= state["open_angle"] + 0.12:
                self.goto("release")
                self.advance(2)
            # The bar rolls in the fingers and contact flickers; only a lid that stopped following
            # the hand means the grasp is lost.
            angles = self._memory.setdefault("angles", [])
            angles.append(state["lid_angle"])
            if self.phase_steps > 5 and angles[-1] - angles[-6] < 0.02 and not state["handle_grasped"]:
                angles.clear()
                self.goto("retry")
            # Aim a little further round the arc than the lid is: the hand leads, the lid follows.
            goal = _rotate_about(grasp, state["hinge_pos"], state["hinge_axis"], 0.3)
            return self.toward(state, goal, 0.8), None, self.grip(CLOSE)
        if self.phase == "retry":
            goal = obs["ee_pos"] + 0.03 * UP
            if self.phase_steps > 4:
                self.goto("approach")
            return self.toward(state, goal), None, self.grip(OPEN)
        # release
        return self.toward(state, state["tcp_target"] + 0.02 * UP), None, self.grip(OPEN)


class PegInsertPolicy(ScriptedPolicy):
    """Grasp the peg near its top, lift it over the hole, centre it, lower it in (re-centring)."""

    task_name = "peg_insert"
    hover = 0.08
    grasp_below_top = 0.022  # TCP this far below the peg's top: pads on the peg, tips clear of it
    carry_clearance = 0.035  # peg bottom above the rim while carrying

    def _plan(self, obs, state):
        tcp = obs["ee_pos"].astype(float)
        grasp = state["peg_top"] - self.grasp_below_top * UP
        bottom, hole = state["peg_bottom"], state["hole"]
        if self.phase == "approach":
            goal = grasp + self.hover * UP
            if self.at(obs, goal, 0.01):
                self.goto("descend")
            return self.toward(state, goal), None, self.grip(OPEN)
        if self.phase == "descend":
            # Keep re-aiming at the peg: it can be nudged while the fingers come down around it.
            if self.at(obs, grasp, 0.004) or self.phase_steps > 15:
                self.goto("close")
            return self.toward(state, grasp, 0.6), None, self.grip(OPEN)
        if self.phase == "close":
            if self.phase_steps >= 4 and obs["gripper_width"][0] < 2 * state["peg_radius"] + 0.006:
                self.goto("lift")
                self.advance(1)
            return self.toward(state, grasp, 0.5), None, self.grip(CLOSE)
        carry_z = tcp[2] + (hole[2] + self.carry_clearance - bottom[2])
        if self.phase == "lift":
            goal = np.array([tcp[0], tcp[1], carry_z])
            if abs(bottom[2] - (hole[2] + self.carry_clearance)) < 0.01:
                self.goto("carry")
            if not state["peg_grasped"] and bottom[2] < 0.01 and self.phase_steps > 6:
                self.goto("approach")  # the peg stayed on the table: grasp again
            return self.toward(state, goal), None, self.grip(CLOSE)
        # Where the TCP must be for the peg's bottom to sit over the hole (the grasp offset is
        # whatever the grasp gave; reading it from the peg keeps the policy closed-loop).
        aim = tcp + np.append(hole[:2] - bottom[:2], 0.0)
        if self.phase == "carry":
            goal = np.array([aim[0], aim[1], carry_z])
            if state["hole_offset"] < 0.0015 and self.at(obs, goal, 0.004):
                self.goto("insert")
                self.advance(2)
            return self.toward(state, goal, 1.0 if state["hole_offset"] > 0.02 else 0.3), None, self.grip(CLOSE)
        if self.phase == "insert":
            depths = self._memory.setdefault("depths", [])
            depths.append(state["insert_depth_now"])
            if state["insert_depth_now"] >= state["insert_depth_goal"]:
                self.advance(3)
            elif self.phase_steps > 6 and depths[-1] - depths[-6] < 0.002:
                depths.clear()
                self.goto("realign")  # jammed on the rim: back off and centre again
            remaining = state["insert_depth_goal"] + 0.008 - state["insert_depth_now"]
            goal = np.array([aim[0], aim[1], tcp[2] - remaining])
            return self.toward(state, goal, 0.3), None, self.grip(CLOSE)
        if self.phase == "realign":
            goal = np.array([aim[0], aim[1], carry_z])
            if self.phase_steps > 3:
                self.goto("carry")
            return self.toward(state, goal, 0.5), None, self.grip(CLOSE)
        return self.toward(state, state["tcp_target"]), None, self.grip(CLOSE)


class BulbUnscrewPolicy(ScriptedPolicy):
    """Regrasp cycles as on the real arm: grasp the glass, turn ~120 degrees counter-clockwise,
    let go, turn back, grasp again, until the bulb is free; then lift, carry and put it down."""

    task_name = "bulb_unscrew"
    hover = 0.07
    turn_per_grasp = 2.1  # radians of wrist travel per grasp (joint 7 has ~2.2 from home)
    place_distance = 0.13  # how far from the socket the bulb is set down
    place_bounds = ((0.33, -0.28), (0.68, 0.28))  # (x, y) box the place must lie in

    def _plan(self, obs, state):
        tcp = obs["ee_pos"].astype(float)
        center = state["bulb_center"]
        yaw = _tcp_yaw(obs["ee_quat"])
        no_turn = np.zeros(3)
        if self.phase == "approach":
            goal = center + self.hover * UP
            if self.at(obs, goal, 0.01):
                self.goto("descend")
            return self.toward(state, goal), no_turn, self.grip(OPEN)
        if self.phase == "descend":
            if self.at(obs, center, 0.004) or self.phase_steps > 15:
                self.goto("close")
            return self.toward(state, center, 0.6), no_turn, self.grip(OPEN)
        if self.phase == "close":
            if self.phase_steps >= 4 and obs["gripper_width"][0] < 2 * state["bulb_radius"] + 0.006:
                self._memory["turn_start"] = yaw
                self.goto("turn")
                self.advance(1)
            return self.toward(state, center, 0.5), no_turn, self.grip(CLOSE)
        if self.phase == "turn":
            if state["free"]:
                self.goto("lift")
                self.advance(2)
            elif _wrap(yaw - self._memory["turn_start"]) >= self.turn_per_grasp:
                self.goto("release")
            # Rise with the thread while turning, so the grasp is not dragged along the glass.
            rise = state["thread_pitch"] * self.max_rotation / (2 * np.pi)
            goal = np.array([center[0], center[1], state["tcp_target"][2] + rise])
            return self.toward(state, goal), np.array([0.0, 0.0, self.max_rotation]), self.grip(CLOSE)
        if self.phase == "release":
            if self.phase_steps >= 3:
                self.goto("unturn")
            return self.toward(state, state["tcp_target"]), no_turn, self.grip(OPEN)
        if self.phase == "unturn":
            back = _wrap(yaw - self._memory["turn_start"])
            if back < 0.05:
                self.goto("descend")
                return self.toward(state, center, 0.5), no_turn, self.grip(OPEN)
            step = min(self.max_rotation, back)
            return self.toward(state, state["tcp_target"]), np.array([0.0, 0.0, -step]), self.grip(OPEN)
        socket = state["socket_top"]
        if self.phase == "lift":
            goal = np.array([tcp[0], tcp[1], tcp[2] + (socket[2] + 0.05 - state["bulb_base"][2])])
            if state["bulb_base"][2] > socket[2] + 0.035:
                self._memory["place"] = self._place(socket[:2])
                self.goto("carry")
            return self.toward(state, goal, 0.6), no_turn, self.grip(CLOSE)
        if self.phase == "carry":
            place = self._memory["place"]
            offset = place - state["bulb_center"][:2]
            goal = np.array([tcp[0] + offset[0], tcp[1] + offset[1], state["tcp_target"][2]])
            if np.linalg.norm(offset) < 0.01:
                self.goto("lower")
            return self.toward(state, goal), no_turn, self.grip(CLOSE)
        if self.phase == "lower":
            # Down until the base is on the table, then a touch more so it rests, not hangs.
            height = state["bulb_base"][2] - TABLE_TOP
            if state["bulb_on_table"] or height < 0.002:
                self.goto("let_go")
            goal = np.array([tcp[0], tcp[1], tcp[2] - height - 0.002])
            return self.toward(state, goal, 0.4), no_turn, self.grip(CLOSE)
        if self.phase == "let_go":
            if self.phase_steps >= 3:
                self.goto("retreat")
                self.advance(3)
            return self.toward(state, state["tcp_target"]), no_turn, self.grip(OPEN)
        return self.toward(state, state["tcp_target"] + 0.02 * UP), no_turn, self.grip(OPEN)

    def _place(self, socket_xy: np.ndarray) -> np.ndarray:
        """Toward the robot if there is room, else sideways toward the middle, away, or beyond."""
        low, high = (np.array(b) for b in self.place_bounds)
        d = self.place_distance
        middle = -1.0 if socket_xy[1] > 0 else 1.0
        for offset in ((-d, 0.0), (0.0, middle * d), (0.0, -middle * d), (d, 0.0)):
            place = socket_xy + offset
            if np.all(place >= low) and np.all(place <= high):
                return place
        return socket_xy + np.array([-d, 0.0])


def _tcp_yaw(quat: np.ndarray) -> float:
    """Heading of the fingers' closing axis (the TCP's y axis) about world z, from (w, x, y, z)."""
    w, x, y, z = (float(v) for v in quat)
    # x and y components of the second column of the quaternion's rotation matrix.
    return float(np.arctan2(1 - 2 * (x * x + z * z), 2 * (x * y - w * z)))


def _wrap(angle: float) -> float:
    """Angle in (-pi, pi]."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _rotate_about(point: np.ndarray, origin: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``point`` rotated by ``angle`` about the line through ``origin`` along unit ``axis``."""
    v = np.asarray(point, dtype=float) - origin
    k = np.asarray(axis, dtype=float)
    v_rot = v * np.cos(angle) + np.cross(k, v) * np.sin(angle) + k * np.dot(k, v) * (1.0 - np.cos(angle))
    return origin + v_rot


SCRIPTED: dict[str, type[ScriptedPolicy]] = {
    p.task_name: p for p in (BoxOpenPolicy, PegInsertPolicy, BulbUnscrewPolicy)
}

# Action noise of the D_PS policies of ``make_policy("partial", ...)``: enough to perturb the path
# and sometimes a grasp, little enough that the give-up stage, not the noise, ends most attempts.
PARTIAL_NOISE = 0.2


def make_policy(kind: str, env: FrankaTaskEnv, seed: int | None = None, noise: float = 0.0) -> Policy:
    """``"scripted"`` (with optional ``noise``), ``"partial"`` (D_PS) or ``"random"`` (D_random)."""
    if kind == "random":
        return RandomPolicy(env, seed)
    try:
        cls = SCRIPTED[env.task.name]
    except KeyError:
        raise ValueError(f"no scripted policy for task {env.task.name!r}") from None
    if kind == "scripted":
        return cls(env, noise=noise, seed=seed)
    if kind == "partial":
        rng = np.random.default_rng(seed)
        final = len(env.task.stage_names) - 1
        stop = int(rng.integers(1, final)) if final > 1 else 1
        return cls(env, noise=max(noise, PARTIAL_NOISE), stop_at_stage=stop, seed=seed)
    raise ValueError(f"unknown policy kind {kind!r}; known: 'scripted', 'partial', 'random'")


def rollout(
    env: FrankaTaskEnv, policy: Policy, seed: int, variant: str | None = None, record: bool = False
) -> dict[str, Any]:
    """Run one episode; returns success, length, final progress and, with ``record``, per-step
    progress, env stage and policy stage."""
    options = {"variant": variant} if variant else None
    obs, info = env.reset(seed=seed, options=options)
    progress, stages, policy_stages = [info["ground_truth"]["progress"]], [info["ground_truth"]["stage"]], []
    success = False
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(policy.act(obs, info))
        steps += 1
        success = success or info["success"]
        if record:
            progress.append(info["ground_truth"]["progress"])
            stages.append(info["ground_truth"]["stage"])
            policy_stages.append(getattr(policy, "stage", 0))
        if terminated or truncated:
            break
    result: dict[str, Any] = {
        "success": success,
        "steps": steps,
        "progress": info["ground_truth"]["progress"],
        "stage": info["ground_truth"]["stage"],
    }
    if record:
        result.update(progress_trace=progress, stage_trace=stages, policy_stage_trace=policy_stages)
    return result
