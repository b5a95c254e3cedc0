"""``learner``: drives episodes, acts at the control rate, assembles transitions and trains RLPD.

Per episode it resets (``reset_mode``, below) and publishes ``EpisodeEvent`` START with the stamp
of the episode's first frame; it acts on complete observations (measured pose + gripper width +
the flow, :class:`flora.rl.transitions.TransitionAssembler`), publishes ``Action`` stamped with
that frame, and trains RLPD (``rl.utd_ratio`` critic steps and one actor step per learner step).
A transition closes when a later frame's shaped reward arrives; success or the episode's step
limit ends the episode (END). An episode's transitions enter the replay buffer when it ends
valid: an invalid episode (below) is logged and its transitions are discarded, never trained on.
Per episode a row goes to ``<run_dir>/episodes.csv`` (return, success, validity, the frame
books, update counts, the worst control-tick interval); checkpoints go to ``<run_dir>``.

Clock modes:

- ``lockstep`` (sim): act on every frame; the sim waits for the action, so the learner step runs
  right after acting while the next frame is rendered.
- ``realtime`` (robot, or the sim in realtime): a timer ticks at ``control_rate_hz`` and acts on
  the newest complete frame. Frames that came since the last action are skipped and their rewards
  summed into the transition; a tick with no new complete frame is a dropped step (nothing is
  sent; the arm keeps the last target). So ``steps = transitions_assembled + frames_dropped``.
  Training must not delay a tick. ``trainer: thread`` (default) runs the learner steps on a thread
  of their own (:class:`flora.rl.background.BackgroundTrainer`), one per action as in lockstep; ``trainer: budget``
  runs one in the tick after acting, only when its measured cost fits in ``train_budget`` of the
  control period (otherwise it is skipped and counted). ``bench/realtime_control.py`` measures both.

Faults: when no new complete frame comes for ``pause_after_s`` (realtime) the episode pauses: the
learner sends nothing (the bridge's watchdog holds the arm), logs ``paused: no camera frame for X
s`` (or which other part is missing), and does not count the ticks as steps; a frame within
``frame_timeout_s`` resumes it, otherwise it ends invalid. Rule for a restarted reward node: the
publishers (DDS GIDs) of the reward topic are taken when an episode starts; a publisher that was
not among them appearing during the episode (a restarted or second reward node) ends the episode
as invalid — a new reward node has not seen the episode's φ(s_0) (and drops such episodes itself,
flora_nodes/reward.py).

Resets (``reset_mode``): ``sim`` calls the ``ResetEpisode`` service; ``hardware`` calls the
bridge's ``flora.go_home`` Trigger, then prompts the operator to reset the objects and waits for
``std_msgs/Bool`` true on the ready topic for ``ready_timeout_s`` (then it stops, saving a
checkpoint); the episode starts with the first frame after the operator's ready.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.rl.actions import ROTATION_SCALE, TRANSLATION_SCALE, to_physical
from flora.rl.background import BackgroundTrainer
from flora.rl.config import RLPDConfig
from flora.rl.observation import FEATURES_PER_ROI
from flora.rl.transitions import Transition, TransitionAssembler
from flora.robot.topics import DriverTopics, FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, episode_event_qos, run_node

PROPRIO_DIM = 8  # end-effector position (3), orientation quaternion x y z w (4), gripper width (1)
LOCKSTEP_TICK_S = 0.005  # lockstep polls fast: the sim waits for every action
SOURCE_CHECK_S = 0.2  # how often the reward topic's publishers are compared with the episode's
CLOCK_MODES = ("lockstep", "realtime")
RESET_MODES = ("sim", "hardware")
TRAINERS = ("thread", "budget")


@dataclass(frozen=True)
class LearnerNodeConfig:
    """Parameters of the ``learner`` node (``rl.*`` are RLPD's own, see flora.rl.config)."""

    task: str = ""  # empty: whatever the sim runs
    variant: str = "default"
    seed: int = 0  # episode e uses seed + e
    max_env_steps: int = 12000  # stop after this many environment steps
    # Time limit of an episode, in transitions (control steps that got a frame). 0: the sim task's own
    # (flora.sim.episode_time_limit: box_open 100, peg_insert 150, bulb_unscrew 300; 100 for another task)
    # — a fixed 100 cut bulb_unscrew, whose scripted demos take ~150 steps, before it could succeed.
    max_episode_steps: int = 0
    roi_names: tuple[str, ...] = ("gripper", "object", "target")
    rotation: bool = False  # act with end-effector rotation as well as translation
    translation_scale: float = TRANSLATION_SCALE  # metres per unit of action (flora.rl.actions explains the default)
    rotation_scale: float = ROTATION_SCALE  # radians per unit of action
    run_dir: str = "runs/learner"
    demo_dir: str = ""  # demonstration bags (*.mcap) for the demo buffer, relabelled with `artifact`
    artifact: str = ""  # the reward artifact the demos are relabelled with (the reward node's)
    roi_spec: str = ""  # RoI spec, for demo bags without a /flora/flow topic
    resume: bool = False
    checkpoint_every: int = 2000  # environment steps between checkpoints
    frame_timeout_s: float = 10.0  # no new complete frame for this long: the episode ends invalid
    restart_settle_s: float = 3.0  # after a reward node restarted: wait this long before the next episode
    # (its subscriptions must match the potential and success publishers, which can take seconds here)
    clock_mode: str = "lockstep"  # "lockstep" (sim waits for actions) or "realtime" (fixed control rate)
    control_rate_hz: float = 10.0  # realtime: control ticks per second
    proprio_slop_s: float = 0.0  # 0: poses carry the camera frame's stamp (sim); > 0: nearest pose within this (arm)
    pause_after_s: float = 1.0  # realtime: no new complete frame for this long pauses the episode
    trainer: str = "thread"  # realtime: "thread" (learner steps on their own thread) or "budget" (in the tick)
    train_budget: float = 0.6  # realtime "budget": share of a control period a tick may spend on a learner step
    # (0: no budget, a learner step every tick however long it takes: only to measure what the budget saves)
    reset_mode: str = "sim"  # "sim" (ResetEpisode service) or "hardware" (go home, wait for the operator)
    go_home_timeout_s: float = 60.0  # hardware: how long the bridge may take to answer go_home
    ready_topic: str = "/flora/operator/ready"  # hardware: std_msgs/Bool true = objects reset, go
    ready_timeout_s: float = 300.0  # hardware: how long to wait for the operator's ready
    rl: RLPDConfig = field(default_factory=RLPDConfig)
    driver: DriverTopics = field(default_factory=DriverTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    def __post_init__(self) -> None:
        if self.clock_mode not in CLOCK_MODES:
            raise ValueError(f"clock_mode must be one of {CLOCK_MODES}, got {self.clock_mode!r}")
        if self.reset_mode not in RESET_MODES:
            raise ValueError(f"reset_mode must be one of {RESET_MODES}, got {self.reset_mode!r}")
        if not self.control_rate_hz > 0:
            raise ValueError(f"control_rate_hz must be positive, got {self.control_rate_hz}")
        if self.max_episode_steps < 0:
            raise ValueError(f"max_episode_steps must be >= 0 (0: the sim task's limit), got {self.max_episode_steps}")
        if not 0 < self.pause_after_s < self.frame_timeout_s:
            raise ValueError(f"need 0 < pause_after_s ({self.pause_after_s}) < frame_timeout_s "
                             f"({self.frame_timeout_s})")
        if self.trainer not in TRAINERS:
            raise ValueError(f"trainer must be one of {TRAINERS}, got {self.trainer!r}")
        if not self.proprio_slop_s >= 0:
            raise ValueError(f"proprio_slop_s must be >= 0, got {self.proprio_slop_s}")
        if not 0 <= self.train_budget <= 1:
            raise ValueError(f"train_budget must be in [0, 1] (a share of the control period), got {self.train_budget}")

    @property
    def act_dim(self) -> int:
        return (6 if self.rotation else 3) + 1

    def episode_limit(self) -> int:
        """``max_episode_steps``, or the sim task's time limit when it is 0."""
        if self.max_episode_steps:
            return self.max_episode_steps
        from flora.sim import episode_time_limit  # mujoco: imported only when the limit is the task's

        return episode_time_limit(self.task)


@dataclass
class EpisodeBooks:
    """What one episode did, for its episodes.csv row; its transitions wait here until it ends valid."""

    steps: int = 0  # control steps: ticks with an action out (lockstep: transitions)
    frames_dropped: int = 0  # realtime ticks that found no new complete frame
    ticks_paused: int = 0  # ticks while paused (not steps)
    pauses: int = 0
    updates: int = 0  # learner steps taken
    updates_skipped: int = 0  # realtime: learner steps that did not fit (budget) or were too far behind (thread)
    tick_interval_max_s: float = 0.0
    ticks_late: int = 0  # realtime ticks that came more than 1.5 control periods after the previous one
    train_s: float = 0.0
    episode_return: float = 0.0
    invalid: str = ""  # why the episode is invalid (empty: valid)
    transitions: list[Transition] = field(default_factory=list)
    step_rows: list[tuple[int, int, float, int]] = field(default_factory=list)


class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner")
        from flora_msgs.msg import Action, EpisodeEvent, FlowState, RewardState
        from flora_msgs.srv import ResetEpisode
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool
        from std_srvs.srv import Trigger

        from flora.rl.checkpoint import open_run

        self.cfg = declare_dataclass_parameters(self, LearnerNodeConfig)
        obs_dim = PROPRIO_DIM + FEATURES_PER_ROI * len(self.cfg.roi_names)
        self.learner = open_run(self.cfg.run_dir, obs_dim, self.cfg.act_dim, self.cfg.rl, self.cfg.resume,
                                demo_buffer=self.load_demos())
        self.assembler = TransitionAssembler(self.cfg.roi_names, self.cfg.episode_limit(),
                                             proprio_slop_ns=round(self.cfg.proprio_slop_s * 1e9))
        self.run_dir = Path(self.cfg.run_dir)
        self.realtime = self.cfg.clock_mode == "realtime"
        self.hardware = self.cfg.reset_mode == "hardware"
        self.episode = self.last_logged_episode() if self.hardware else 0
        self.books = EpisodeBooks()
        self.gripper_width: dict[int, float] = {}
        self.state = "reset"
        now = time.monotonic()
        self.last_progress = now  # when the learner last got a new complete frame (or started waiting)
        self.arrived = {"pose": now, "flow": now, "reward": now}  # last arrival of each part
        self.started = now
        self.last_tick: float | None = None
        self.next_source_check = now
        self.reward_gids: frozenset[bytes] = frozenset()
        self.acting = False  # an action is out whose transition has not closed
        self.paused_since: float | None = None
        self.train_cost_s: float | None = None  # running estimate of one learner step (realtime budget)
        self.env_steps = self.learner.env_steps  # committed (in thread mode some may still be on their way in)
        self.next_checkpoint = self.env_steps + self.cfg.checkpoint_every
        self.trainer = None
        if self.realtime and self.cfg.trainer == "thread":
            self.trainer = BackgroundTrainer(self.learner, self.save_now, self.get_logger().error)
        self.updates_at_start, self.train_s_at_start, self.skipped_at_start = 0, 0.0, 0
        self.pending = None  # the future of a reset or go_home call
        self.pending_since = now
        self.ready_since: float | None = None
        self.settle_until = 0.0  # no episode starts before this (a restarted reward node is matching)
        self.operator_ready = False
        self.latest_pose_stamp = 0
        self.early: dict[int, list] = {}
        self.ResetRequest = ResetEpisode.Request
        self.TriggerRequest = Trigger.Request

        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_action = self.create_publisher(Action, self.cfg.flora.action, qos)
        self.pub_event = self.create_publisher(EpisodeEvent, self.cfg.flora.episode_event, episode_event_qos())
        if self.hardware:
            self.reset_client = self.create_client(Trigger, self.cfg.flora.go_home)
            self.create_subscription(Bool, self.cfg.ready_topic, self.on_ready, qos)
        else:
            self.reset_client = self.create_client(ResetEpisode, self.cfg.flora.reset_service)
        self.create_subscription(PoseStamped, self.cfg.driver.current_pose, self.on_pose, qos)
        self.create_subscription(JointState, self.cfg.driver.joint_states, self.on_joints, qos)
        self.create_subscription(FlowState, self.cfg.flora.flow, self.on_flow, qos)
        self.create_subscription(RewardState, self.cfg.flora.reward, self.on_reward, qos)
        self.create_timer(1.0 / self.cfg.control_rate_hz if self.realtime else LOCKSTEP_TICK_S, self.tick)
        self.get_logger().info(f"RLPD on obs {obs_dim} / act {self.cfg.act_dim}, {self.learner.config.num_critics} "
                               f"critics, UTD {self.learner.config.utd_ratio}; {self.cfg.clock_mode}"
                               + (f" at {self.cfg.control_rate_hz:g} Hz, training {self.cfg.trainer}"
                                  if self.realtime else "")
                               + f", {self.cfg.reset_mode} resets; run dir {self.run_dir}; "
                               f"{self.learner.env_steps} env steps so far")

    def load_demos(self):
        """The demo buffer (RLPD's offline half of every batch), or None without ``demo_dir``."""
        if not self.cfg.demo_dir:
            return None
        from flora.artifact import RewardArtifact
        from flora.rl.demo_bags import demo_episodes
        from flora.rl.demos import demo_buffer

        bags = sorted(Path(self.cfg.demo_dir).glob("*.mcap"))
        if not bags or not self.cfg.artifact:
            raise ValueError(f"demo_dir {self.cfg.demo_dir!r} needs *.mcap bags and the 'artifact' parameter")
        artifact = RewardArtifact.load(self.cfg.artifact)
        episodes = demo_episodes(bags, artifact, self.cfg.task or artifact.provenance.get("task", ""),
                                 self.cfg.roi_spec or None, self.cfg.roi_names, self.cfg.translation_scale,
                                 self.cfg.rotation_scale, self.cfg.rotation)
        buffer = demo_buffer(episodes)
        self.get_logger().info(f"demo buffer: {len(buffer)} transitions from {len(episodes)} demos in "
                               f"{self.cfg.demo_dir}, relabelled with {self.cfg.artifact}")
        return buffer

    def last_logged_episode(self) -> int:
        """Hardware episodes are numbered by the learner: a resumed run goes on after its last row."""
        path = Path(self.cfg.run_dir) / "episodes.csv"
        if not path.exists():
            return 0
        with path.open() as f:
            return max((int(row["episode"]) for row in csv.DictReader(f)), default=0)

    # --- inputs ---------------------------------------------------------------------------------
    def on_joints(self, msg) -> None:
        if "gripper_width" in msg.name:
            self.gripper_width[convert.stamp_ns_of(msg)] = float(msg.position[list(msg.name).index("gripper_width")])
            if len(self.gripper_width) > 200:
                for stamp in sorted(self.gripper_width)[:100]:
                    del self.gripper_width[stamp]

    def on_pose(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        self.latest_pose_stamp = max(self.latest_pose_stamp, stamp)
        self.arrived["pose"] = time.monotonic()
        position, quaternion = sensors.pose_from_msg(msg)
        width = self.gripper_width.get(stamp)
        if width is None:  # a real gripper reports at its own rate: the nearest width within the slop
            near = min(self.gripper_width, key=lambda s: abs(s - stamp), default=None)
            slop_ns = self.cfg.proprio_slop_s * 1e9
            width = self.gripper_width[near] if near is not None and abs(near - stamp) <= slop_ns else 0.0
        self.assembler.add_proprio(stamp, np.concatenate([position, quaternion, [width]]))

    def on_flow(self, msg) -> None:
        part = (convert.stamp_ns_of(msg), msg.step, convert.motion_flow_from_msg(msg))
        self.route(msg.episode, "flow", lambda: self.assembler.add_flow(*part))

    def on_reward(self, msg) -> None:
        part = (convert.stamp_ns_of(msg), msg.reward, msg.success, msg.done)
        self.route(msg.episode, "reward", lambda: self.assembler.add_reward(*part))

    def on_ready(self, msg) -> None:
        if msg.data and self.state == "awaiting_ready":
            self.operator_ready = True

    def route(self, episode: int, kind: str, add) -> None:
        """Parts of the current episode go in now, of the next one when it starts, older ones nowhere."""
        if episode == self.episode and self.state == "running":
            self.arrived[kind] = time.monotonic()
            add()
        elif episode > self.episode:
            self.early.setdefault(episode, []).append(add)

    # --- the loop -------------------------------------------------------------------------------
    def tick(self) -> None:
        now = time.monotonic()
        if self.last_tick is not None:
            interval = now - self.last_tick
            self.books.tick_interval_max_s = max(self.books.tick_interval_max_s, interval)
            if self.realtime and interval > 1.5 / self.cfg.control_rate_hz:
                self.books.ticks_late += 1
        self.last_tick = now
        if self.state == "done":
            return
        if self.state == "reset":
            self.start_reset()
        elif self.state in ("resetting", "homing", "awaiting_ready"):
            self.finish_reset()
        elif self.state == "running":
            if self.realtime:
                self.control_step(now)
            else:
                self.lockstep_step()
        if self.trainer is not None and self.trainer.error is not None:
            raise RuntimeError("the training thread failed; stopping") from self.trainer.error
        if self.realtime and self.trainer is None:
            self.train_within_budget(now)

    def graph_ready(self) -> str | None:
        """What the learner still waits for before an episode (None: everything is there)."""
        if not self.reset_client.service_is_ready():
            return f"the {'go-home' if self.hardware else 'reset'} service {self.reset_client.srv_name}"
        for topic in (self.cfg.driver.current_pose, self.cfg.flora.flow, self.cfg.flora.reward):
            if self.count_publishers(topic) < 1:
                return f"a publisher of {topic}"
        if self.count_subscribers(self.cfg.flora.action) < 1:
            return f"a subscriber of {self.cfg.flora.action} (the bridge)"
        return None

    def start_reset(self) -> None:
        if time.monotonic() < self.settle_until:
            return
        missing = self.graph_ready()
        if missing is not None:
            self.ready_since = None
            self.waiting(missing)
            return
        if self.ready_since is None:  # discovered is not yet matched: give matching a moment
            self.ready_since = time.monotonic()
        if time.monotonic() - self.ready_since < 1.0:
            return
        self.pending_since = time.monotonic()
        if self.hardware:
            self.get_logger().info(f"episode {self.episode + 1}: moving home ({self.cfg.flora.go_home})")
            self.pending = self.reset_client.call_async(self.TriggerRequest())
            self.state = "homing"
            return
        request = self.ResetRequest(task=self.cfg.task, variant=self.cfg.variant, seed=self.cfg.seed + self.episode)
        self.pending = self.reset_client.call_async(request)
        self.state = "resetting"

    def finish_reset(self) -> None:
        waited = time.monotonic() - self.pending_since
        if self.state == "awaiting_ready":
            if self.operator_ready:
                self.begin_episode(self.episode + 1, self.latest_pose_stamp + 1)
            elif waited > self.cfg.ready_timeout_s:
                self.stop(f"no operator ready on {self.cfg.ready_topic} within {self.cfg.ready_timeout_s:g} s")
            return
        if not self.pending.done():
            if self.state == "homing" and waited > self.cfg.go_home_timeout_s:
                self.stop(f"{self.cfg.flora.go_home} did not answer within {self.cfg.go_home_timeout_s:g} s")
            return
        reply = self.pending.result()
        if self.state == "homing":
            if not reply.success:
                self.stop(f"the arm did not reach home: {reply.message}")
                return
            self.operator_ready = False
            self.pending_since = time.monotonic()
            self.state = "awaiting_ready"
            self.get_logger().warning(
                f"the arm is home. Reset the objects for episode {self.episode + 1}, then publish true on "
                f"{self.cfg.ready_topic} (e.g. `ros2 topic pub --once {self.cfg.ready_topic} std_msgs/msg/Bool "
                f"\"{{data: true}}\"`); waiting {self.cfg.ready_timeout_s:g} s")
            return
        if not reply.ok:
            raise RuntimeError(f"reset refused: {reply.message}")
        self.begin_episode(reply.episode, reply.first_frame_stamp.sec * 1_000_000_000 + reply.first_frame_stamp.nanosec)

    def begin_episode(self, episode: int, start: int) -> None:
        self.episode = episode
        self.assembler.start_episode(start)
        now = time.monotonic()
        self.arrived = dict.fromkeys(self.arrived, now)
        for add in self.early.pop(self.episode, []):  # flow/reward parts that beat the reset reply
            add()
        self.early = {e: parts for e, parts in self.early.items() if e > self.episode}
        self.books = EpisodeBooks()
        if self.trainer is not None:
            self.updates_at_start, self.train_s_at_start = self.trainer.updates, self.trainer.train_s
            self.skipped_at_start = self.trainer.skipped
        self.acting = False
        self.paused_since = None
        self.reward_gids = self.reward_publishers()
        self.next_source_check = now + SOURCE_CHECK_S
        self.pub_event.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_START, self.episode, start, task=self.cfg.task, variant=self.cfg.variant,
            seed=self.cfg.seed + self.episode)))
        self.last_progress = now
        self.state = "running"

    def reward_publishers(self) -> frozenset[bytes]:
        return frozenset(bytes(info.endpoint_gid) for info in self.get_publishers_info_by_topic(self.cfg.flora.reward))

    def reward_source_changed(self, now: float) -> str | None:
        """The rule for a restarted reward node: a reward publisher (DDS GID) the episode did not start with.

        Only new publishers count: a killed node's GID can linger in discovery for seconds and vanish
        during a later episode, which says nothing about that episode's rewards (a node that died and
        stays dead stops the rewards, and the pause/timeout rule ends the episode)."""
        if now < self.next_source_check:
            return None
        self.next_source_check = now + SOURCE_CHECK_S
        new = self.reward_publishers() - self.reward_gids
        if not new:
            return None
        return (f"a new publisher of {self.cfg.flora.reward} appeared mid-episode (the reward node restarted?): "
                "it never saw this episode's first frame, so its rewards for it cannot be trusted")

    def lockstep_step(self) -> None:
        changed = self.reward_source_changed(time.monotonic())
        if changed:
            self.settle_until = time.monotonic() + self.cfg.restart_settle_s
            self.end_invalid(changed)
            return
        obs, closed = self.assembler.poll()
        if closed is not None:
            self.books.steps += 1
            if self.record(closed):
                return
        if obs is None:
            self.waiting("complete frame (pose, flow and reward)")
            return
        self.act(obs)
        self.train()  # while the frame this action causes is on its way

    def control_step(self, now: float) -> None:
        """One realtime control tick: close the pending transition with the newest frame and act on it."""
        changed = self.reward_source_changed(now)
        if changed:
            self.settle_until = now + self.cfg.restart_settle_s
            self.end_invalid(changed)
            return
        obs, closed = self.assembler.poll()
        silent = now - self.last_progress
        if closed is not None or obs is not None:
            if self.paused_since is not None:
                self.get_logger().info(f"resumed episode {self.episode} after {now - self.paused_since:.1f} s")
                self.paused_since = None
            self.last_progress = now
        elif silent > self.cfg.frame_timeout_s:
            what, why = self.missing_parts(now)
            self.end_invalid(f"no {what} for {silent:.1f} s{why}")
            return
        elif silent > self.cfg.pause_after_s and self.paused_since is None:
            self.paused_since = now
            self.books.pauses += 1
            what, why = self.missing_parts(now)
            self.get_logger().warning(
                f"paused: no {what} for {silent:.1f} s{why} in episode {self.episode}; sending "
                f"no actions (the bridge holds the arm); ending it as invalid after {self.cfg.frame_timeout_s:g} s")
        if self.acting:
            if closed is not None:
                self.books.steps += 1
            elif self.paused_since is not None:
                self.books.ticks_paused += 1
            else:
                self.books.steps += 1
                self.books.frames_dropped += 1  # late or missing: nothing new to act on this tick
        if closed is not None and self.record(closed):
            return
        if obs is not None:
            self.act(obs)

    def missing_parts(self, now: float) -> tuple[str, str]:
        """Which input went quiet, in the words an operator needs ("camera frame" covers camera → tracker)."""
        late = {k for k, t in self.arrived.items() if now - t > self.cfg.pause_after_s}
        if "flow" in late:
            return "camera frame", f" (no {self.cfg.flora.flow}: camera → tracker)"
        if "pose" in late:
            return "pose", f" (no {self.cfg.driver.current_pose} from the driver)"
        if "reward" in late:
            return "reward", f" (no {self.cfg.flora.reward}: potential → success → reward)"
        return "complete frame", " (pose, flow and reward of one stamp)"

    def record(self, closed: Transition) -> bool:
        """Keep a closed transition for the episode's end; True when it ended the episode."""
        self.acting = False
        self.books.transitions.append(closed)
        self.books.episode_return += closed.reward
        self.books.step_rows.append((self.episode, len(self.books.transitions), closed.reward, int(closed.success)))
        if closed.terminated or closed.truncated:
            self.end_episode(closed.stamp_ns, closed.success)
            return True
        return False

    def act(self, obs) -> None:
        action = self.trainer.act(obs.vector) if self.trainer is not None else self.learner.act(obs.vector)
        self.assembler.act(obs.stamp_ns, action)
        self.pub_action.publish(convert.to_ros("flora_msgs/msg/Action", convert.action_fields(
            *self.physical(action), obs.stamp_ns, self.episode, obs.step + 1)))
        self.acting = True
        self.last_progress = time.monotonic()
        if self.trainer is not None:
            self.trainer.grant()

    def train(self) -> None:
        start = time.monotonic()
        if self.learner.train_step() is not None:
            cost = time.monotonic() - start
            self.books.updates += 1
            self.books.train_s += cost
            self.train_cost_s = cost if self.train_cost_s is None else 0.8 * self.train_cost_s + 0.2 * cost

    def train_within_budget(self, tick_start: float) -> None:
        """Realtime: one learner step if its estimated cost fits in this tick's share of the control period."""
        if not self.learner.ready:
            return
        left = self.cfg.train_budget / self.cfg.control_rate_hz - (time.monotonic() - tick_start)
        if self.cfg.train_budget > 0 and self.train_cost_s is not None and self.train_cost_s > left:
            self.books.updates_skipped += 1
            self.train_cost_s *= 0.95  # forget a slow spell slowly, so training resumes when the load drops
            return
        self.train()

    def physical(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        """[-1, 1] policy action → (end-effector delta in metres / radians, gripper in [0, 1])."""
        return to_physical(action, self.cfg.translation_scale, self.cfg.rotation_scale, self.cfg.rotation)

    def end_invalid(self, reason: str) -> None:
        self.books.invalid = reason
        self.get_logger().warning(f"episode {self.episode} invalid: {reason}; abandoning it (its "
                                  f"{len(self.books.transitions)} transitions are not trained on) and resetting")
        self.end_episode(self.assembler.last_stamp_ns, False)

    def end_episode(self, stamp_ns: int, success: bool) -> None:
        self.pub_event.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_END, self.episode, stamp_ns, task=self.cfg.task, variant=self.cfg.variant,
            seed=self.cfg.seed + self.episode, success=success)))
        b = self.books
        valid = not b.invalid
        if valid and self.trainer is not None:
            self.trainer.commit(b.transitions)
        elif valid:
            for t in b.transitions:
                self.learner.observe(t.obs, t.action, t.reward, t.next_obs, t.terminated, t.truncated)
        if valid:
            self.env_steps += len(b.transitions)
        if self.trainer is not None:
            b.updates = self.trainer.updates - self.updates_at_start
            b.train_s = self.trainer.train_s - self.train_s_at_start
            b.updates_skipped = self.trainer.skipped - self.skipped_at_start
        stats = self.assembler.stats
        metrics = self.learner.last_metrics
        row = {"episode": self.episode, "env_steps": self.env_steps, "steps": b.steps,
               "return": round(b.episode_return, 6), "success": int(success),
               "wall_s": round(time.monotonic() - self.started, 3),
               "critic_loss": metrics.get("critic_loss", ""), "actor_loss": metrics.get("actor_loss", ""),
               "temperature": metrics.get("temperature", ""), "clock_mode": self.cfg.clock_mode,
               "valid": int(valid), "invalid_reason": b.invalid, "transitions_assembled": stats.transitions,
               "transitions_kept": len(b.transitions) if valid else 0, "frames_dropped": b.frames_dropped,
               "frames_skipped": stats.frames_skipped, "rewards_summed": stats.rewards_summed,
               "frames_incomplete": stats.frames_incomplete, "stale_parts": stats.stale, "pauses": b.pauses,
               "ticks_paused": b.ticks_paused, "updates": b.updates, "updates_skipped": b.updates_skipped,
               "train_ms_mean": round(1000 * b.train_s / b.updates, 2) if b.updates else "",
               "tick_interval_max_ms": round(1000 * b.tick_interval_max_s, 1), "ticks_late": b.ticks_late}
        if valid:
            with (self.run_dir / "steps.csv").open("a", newline="") as f:  # per-step rewards, for reward curves
                steps = csv.writer(f)
                if f.tell() == 0:
                    steps.writerow(["episode", "step", "reward", "success"])
                steps.writerows(b.step_rows)
        path = self.run_dir / "episodes.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)
        self.get_logger().info(
            f"episode {self.episode}: {'success' if success else 'failure'}{'' if valid else ' (invalid)'} in "
            f"{b.steps} steps ({stats.transitions} transitions, {b.frames_dropped} dropped, {stats.frames_skipped} "
            f"frames skipped), return {b.episode_return:.3f}, {self.env_steps} env steps, "
            f"{self.learner.agent.num_critic_updates} critic updates")
        self.books = EpisodeBooks()
        self.acting = False
        if self.env_steps >= self.cfg.max_env_steps:
            self.finish()
            self.get_logger().info(f"reached {self.cfg.max_env_steps} env steps; done")
            raise SystemExit(0)
        if self.env_steps >= self.next_checkpoint:
            self.save()
        self.state = "reset"
        self.last_progress = time.monotonic()

    def waiting(self, what: str) -> None:
        if time.monotonic() - self.last_progress <= self.cfg.frame_timeout_s:
            return
        if self.state == "running":
            # A frame part was lost: the episode cannot go on exactly. End it and start a new one.
            self.end_invalid(f"no {what} for {self.cfg.frame_timeout_s:.0f} s")
            return
        self.get_logger().warning(f"paused: waiting for {what}; sending nothing (the bridge holds the arm)",
                                  throttle_duration_sec=self.cfg.frame_timeout_s)

    def stop(self, reason: str) -> None:
        """Hardware resets that cannot go on: say why, keep what was learned, and exit with an error."""
        self.get_logger().error(f"{reason}; stopping (the arm holds)")
        self.finish()
        raise SystemExit(1)

    def save(self) -> None:
        """A checkpoint now, or (thread mode) as soon as the training thread is between learner steps."""
        self.next_checkpoint = self.env_steps + self.cfg.checkpoint_every
        if self.trainer is not None:
            self.trainer.request_save()
        else:
            self.save_now()

    def save_now(self) -> None:
        from flora.rl.checkpoint import save_checkpoint

        path = save_checkpoint(self.run_dir, self.learner)
        self.get_logger().info(f"checkpoint {path}")

    def finish(self) -> None:
        """Stop training (the thread takes in what is queued) and keep a final checkpoint."""
        if self.state == "done":
            return
        self.state = "done"
        if self.trainer is not None:
            self.trainer.close()
        if self.learner.env_steps > 0:
            self.save_now()

    def close(self) -> None:
        self.finish()


def main() -> int:
    return run_node(LearnerNode)


if __name__ == "__main__":
    raise SystemExit(main())
