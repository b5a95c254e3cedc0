"""``learner``: drives episodes, acts at the control rate, assembles transitions and trains RLPD.

Per episode it calls ``ResetEpisode`` and publishes ``EpisodeEvent`` START with the stamp of the
episode's first frame; it then acts on every complete observation (measured pose + gripper width
+ the flow, :class:`flora.rl.transitions.TransitionAssembler`), publishes ``Action`` stamped with
that frame, and takes the RLPD updates (``rl.utd_ratio`` critic steps and one actor step) while
the next frame is on its way — in lockstep the sim waits for the action, so compute never races
the robot. A transition closes when the next frame's shaped reward arrives; success or the
episode's step limit ends the episode (END). Episode returns, success and losses are logged and
appended to ``<run_dir>/episodes.csv``; checkpoints go to ``<run_dir>`` (resume with ``resume``).

When frames stop coming for ``frame_timeout_s`` the learner says which input is missing and
waits (it sends nothing, so the bridge's watchdog holds the arm).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.rl.config import RLPDConfig
from flora.rl.observation import FEATURES_PER_ROI
from flora.rl.transitions import TransitionAssembler
from flora.robot.topics import DriverTopics, FloraTopics
from flora_msgs_py import convert, sensors
from flora_nodes.node_support import declare_dataclass_parameters, run_node

PROPRIO_DIM = 8  # end-effector position (3), orientation quaternion x y z w (4), gripper width (1)


@dataclass(frozen=True)
class LearnerNodeConfig:
    """Parameters of the ``learner`` node (``rl.*`` are RLPD's own, see flora.rl.config)."""

    task: str = ""  # empty: whatever the sim runs
    variant: str = "default"
    seed: int = 0  # episode e uses seed + e
    max_env_steps: int = 12000  # stop after this many environment steps
    max_episode_steps: int = 100  # time limit of an episode, in control steps
    roi_names: tuple[str, ...] = ("gripper", "object", "target")
    rotation: bool = False  # act with end-effector rotation as well as translation
    translation_scale: float = 0.02  # metres per unit of action
    rotation_scale: float = 0.25  # radians per unit of action
    run_dir: str = "runs/learner"
    demo_dir: str = ""  # demonstration bags (*.mcap) for the demo buffer, relabelled with `artifact`
    artifact: str = ""  # the reward artifact the demos are relabelled with (the reward node's)
    roi_spec: str = ""  # RoI spec, for demo bags without a /flora/flow topic
    resume: bool = False
    checkpoint_every: int = 2000  # environment steps between checkpoints
    frame_timeout_s: float = 10.0
    rl: RLPDConfig = field(default_factory=RLPDConfig)
    driver: DriverTopics = field(default_factory=DriverTopics)
    flora: FloraTopics = field(default_factory=FloraTopics)

    @property
    def act_dim(self) -> int:
        return (6 if self.rotation else 3) + 1


class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner")
        from flora_msgs.msg import Action, EpisodeEvent, FlowState, RewardState
        from flora_msgs.srv import ResetEpisode
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState

        from flora.rl.checkpoint import open_run

        self.cfg = declare_dataclass_parameters(self, LearnerNodeConfig)
        obs_dim = PROPRIO_DIM + FEATURES_PER_ROI * len(self.cfg.roi_names)
        self.learner = open_run(self.cfg.run_dir, obs_dim, self.cfg.act_dim, self.cfg.rl, self.cfg.resume,
                                demo_buffer=self.load_demos())
        self.assembler = TransitionAssembler(self.cfg.roi_names, self.cfg.max_episode_steps)
        self.run_dir = Path(self.cfg.run_dir)
        self.episode = 0
        self.episode_return = 0.0
        self.episode_steps = 0
        self.gripper_width: dict[int, float] = {}
        self.state = "reset"
        self.last_progress = time.monotonic()
        self.started = time.monotonic()
        self.next_checkpoint = self.learner.env_steps + self.cfg.checkpoint_every
        self.reset_future = None
        self.ready_since: float | None = None
        self.early: dict[int, list] = {}
        self.step_rows: list[tuple[int, int, float, int]] = []
        self.ResetRequest = ResetEpisode.Request

        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_action = self.create_publisher(Action, self.cfg.flora.action, qos)
        self.pub_event = self.create_publisher(EpisodeEvent, self.cfg.flora.episode_event, qos)
        self.reset_client = self.create_client(ResetEpisode, self.cfg.flora.reset_service)
        self.create_subscription(PoseStamped, self.cfg.driver.current_pose, self.on_pose, qos)
        self.create_subscription(JointState, self.cfg.driver.joint_states, self.on_joints, qos)
        self.create_subscription(FlowState, self.cfg.flora.flow, self.on_flow, qos)
        self.create_subscription(RewardState, self.cfg.flora.reward, self.on_reward, qos)
        self.create_timer(0.005, self.tick)
        self.get_logger().info(f"RLPD on obs {obs_dim} / act {self.cfg.act_dim}, {self.learner.config.num_critics} "
                               f"critics, UTD {self.learner.config.utd_ratio}; run dir {self.run_dir}; "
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

    # --- inputs ---------------------------------------------------------------------------------
    def on_joints(self, msg) -> None:
        if "gripper_width" in msg.name:
            self.gripper_width[convert.stamp_ns_of(msg)] = float(msg.position[list(msg.name).index("gripper_width")])
            if len(self.gripper_width) > 200:
                for stamp in sorted(self.gripper_width)[:100]:
                    del self.gripper_width[stamp]

    def on_pose(self, msg) -> None:
        stamp = convert.stamp_ns_of(msg)
        position, quaternion = sensors.pose_from_msg(msg)
        width = self.gripper_width.get(stamp, 0.0)
        self.assembler.add_proprio(stamp, np.concatenate([position, quaternion, [width]]))

    def on_flow(self, msg) -> None:
        part = (convert.stamp_ns_of(msg), msg.step, convert.motion_flow_from_msg(msg))
        self.route(msg.episode, lambda: self.assembler.add_flow(*part))

    def on_reward(self, msg) -> None:
        part = (convert.stamp_ns_of(msg), msg.reward, msg.success, msg.done)
        self.route(msg.episode, lambda: self.assembler.add_reward(*part))

    def route(self, episode: int, add) -> None:
        """Parts of the current episode go in now, of the next one when it starts, older ones nowhere."""
        if episode == self.episode and self.state == "running":
            add()
        elif episode > self.episode:
            self.early.setdefault(episode, []).append(add)

    # --- the loop -------------------------------------------------------------------------------
    def tick(self) -> None:
        if self.state == "done":
            return
        if self.state == "reset":
            self.start_reset()
        elif self.state == "resetting":
            self.finish_reset()
        elif self.state == "running":
            self.run_step()

    def graph_ready(self) -> str | None:
        """What the learner still waits for before its first episode (None: everything is there)."""
        if not self.reset_client.service_is_ready():
            return f"the reset service {self.cfg.flora.reset_service}"
        for topic in (self.cfg.driver.current_pose, self.cfg.flora.flow, self.cfg.flora.reward):
            if self.count_publishers(topic) < 1:
                return f"a publisher of {topic}"
        if self.count_subscribers(self.cfg.flora.action) < 1:
            return f"a subscriber of {self.cfg.flora.action} (the bridge)"
        return None

    def start_reset(self) -> None:
        missing = self.graph_ready()
        if missing is not None:
            self.ready_since = None
            self.waiting(missing)
            return
        if self.ready_since is None:  # discovered is not yet matched: give matching a moment
            self.ready_since = time.monotonic()
        if time.monotonic() - self.ready_since < 1.0:
            return
        request = self.ResetRequest(task=self.cfg.task, variant=self.cfg.variant, seed=self.cfg.seed + self.episode)
        self.reset_future = self.reset_client.call_async(request)
        self.state = "resetting"

    def finish_reset(self) -> None:
        if not self.reset_future.done():
            return
        reply = self.reset_future.result()
        if not reply.ok:
            raise RuntimeError(f"reset refused: {reply.message}")
        self.episode = reply.episode
        start = reply.first_frame_stamp.sec * 1_000_000_000 + reply.first_frame_stamp.nanosec
        self.assembler.start_episode(start)
        for add in self.early.pop(self.episode, []):  # flow/reward parts that beat the reset reply
            add()
        self.early = {e: parts for e, parts in self.early.items() if e > self.episode}
        self.episode_return, self.episode_steps = 0.0, 0
        self.pub_event.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_START, self.episode, start, task=self.cfg.task, variant=self.cfg.variant,
            seed=self.cfg.seed + self.episode)))
        self.last_progress = time.monotonic()
        self.state = "running"

    def run_step(self) -> None:
        obs, closed = self.assembler.poll()
        if closed is not None:
            self.learner.observe(closed.obs, closed.action, closed.reward, closed.next_obs, closed.terminated,
                                 closed.truncated)
            self.episode_return += closed.reward
            self.episode_steps += 1
            self.step_rows.append((self.episode, self.episode_steps, closed.reward, int(closed.success)))
            if closed.terminated or closed.truncated:
                self.end_episode(closed)
                return
        if obs is None:
            self.waiting("complete frame (pose, flow and reward)")
            return
        action = self.learner.act(obs.vector)
        self.assembler.act(obs.stamp_ns, action)
        self.pub_action.publish(convert.to_ros("flora_msgs/msg/Action", convert.action_fields(
            *self.physical(action), obs.stamp_ns, self.episode, obs.step + 1)))
        self.last_progress = time.monotonic()
        self.learner.train_step()  # while the frame this action causes is on its way
        if self.learner.env_steps >= self.next_checkpoint:
            self.save()

    def physical(self, action: np.ndarray) -> tuple[np.ndarray, float]:
        """[-1, 1] policy action → (end-effector delta in metres / radians, gripper in [0, 1])."""
        a = np.clip(action, -1.0, 1.0)
        delta = a[:3] * self.cfg.translation_scale
        if self.cfg.rotation:
            delta = np.concatenate([delta, a[3:6] * self.cfg.rotation_scale])
        return delta, float((a[-1] + 1.0) / 2.0)

    def end_episode(self, last) -> None:
        self.pub_event.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
            convert.EPISODE_END, self.episode, last.stamp_ns, task=self.cfg.task, variant=self.cfg.variant,
            seed=self.cfg.seed + self.episode, success=last.success)))
        metrics = self.learner.last_metrics
        row = {"episode": self.episode, "env_steps": self.learner.env_steps, "steps": self.episode_steps,
               "return": round(self.episode_return, 6), "success": int(last.success),
               "wall_s": round(time.monotonic() - self.started, 3),
               "critic_loss": metrics.get("critic_loss", ""), "actor_loss": metrics.get("actor_loss", ""),
               "temperature": metrics.get("temperature", "")}
        with (self.run_dir / "steps.csv").open("a", newline="") as f:  # per-step rewards, for reward curves
            steps = csv.writer(f)
            if f.tell() == 0:
                steps.writerow(["episode", "step", "reward", "success"])
            steps.writerows(self.step_rows)
        self.step_rows = []
        path = self.run_dir / "episodes.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)
        self.get_logger().info(f"episode {self.episode}: {'success' if last.success else 'failure'} in "
                               f"{self.episode_steps} steps, return {self.episode_return:.3f}, "
                               f"{self.learner.env_steps} env steps, {self.learner.agent.num_critic_updates} "
                               f"critic updates")
        if self.learner.env_steps >= self.cfg.max_env_steps:
            self.save()
            self.get_logger().info(f"reached {self.cfg.max_env_steps} env steps; done")
            self.state = "done"
            raise SystemExit(0)
        self.state = "reset"

    def waiting(self, what: str) -> None:
        if time.monotonic() - self.last_progress <= self.cfg.frame_timeout_s:
            return
        if self.state == "running":
            # A frame part was lost: the episode cannot go on exactly. End it and start a new one.
            self.get_logger().warning(f"no {what} for {self.cfg.frame_timeout_s:.0f} s in episode {self.episode}; "
                                      "abandoning it and resetting")
            self.pub_event.publish(convert.to_ros("flora_msgs/msg/EpisodeEvent", convert.episode_event_fields(
                convert.EPISODE_END, self.episode, self.assembler.last_stamp_ns, task=self.cfg.task,
                variant=self.cfg.variant, seed=self.cfg.seed + self.episode)))
            self.state = "reset"
            self.last_progress = time.monotonic()
            return
        self.get_logger().warning(f"paused: waiting for {what}; sending nothing (the bridge holds the arm)",
                                  throttle_duration_sec=self.cfg.frame_timeout_s)

    def save(self) -> None:
        from flora.rl.checkpoint import save_checkpoint

        path = save_checkpoint(self.run_dir, self.learner)
        self.next_checkpoint = self.learner.env_steps + self.cfg.checkpoint_every
        self.get_logger().info(f"checkpoint {path}")

    def close(self) -> None:
        if self.learner.env_steps > 0 and self.state != "done":
            self.save()


def main() -> int:
    return run_node(LearnerNode)


if __name__ == "__main__":
    raise SystemExit(main())
