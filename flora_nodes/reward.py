"""``reward``: PotentialState + SuccessSignal → RewardState by PBRS-MS, one episode at a time.

Potentials and success signals of the same camera frame share a header stamp; the node pairs
them by stamp and processes frames in order. Step 0 of an episode (its first frame) starts the
shaper with φ(s_0) and publishes nothing; every later frame publishes the reward of the
transition into it. A success ends the episode (absorbing terminal, see ``flora.shaping``); with
``confirm_success`` only one on a frame the program puts in its last stage (others are refused, logged).

An episode whose step 0 this node did not see (it was started, or restarted, mid-episode) is not
scored at all: without φ(s_0) and the milestones reached so far its rewards would be silently
wrong. It says so once and scores again from the next episode's first frame; the learner, which
watches the reward topic's publishers, ends such an episode as invalid. A frame whose success
signal was lost (a later one arrived first) is skipped rather than waited for forever.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from flora.robot.topics import FloraTopics
from flora_msgs_py import convert
from flora_nodes.node_support import declare_dataclass_parameters, run_node


@dataclass(frozen=True)
class RewardNodeConfig:
    """Parameters of the ``reward`` node."""

    artifact: str = ""  # path of the reward artifact: γ, K, φ_max and bonuses come from it
    terminate_on_success: bool = True  # success ends the episode (terminal transition)
    # A success counts only on a frame the program puts in its last stage (flora.reward.EpisodeReward):
    # for a success source that can be fooled, such as a classifier trained on a few demos' frames.
    confirm_success: bool = False
    flora: FloraTopics = field(default_factory=FloraTopics)


class RewardNode(Node):
    def __init__(self) -> None:
        super().__init__("reward")
        from flora_msgs.msg import PotentialState, RewardState, SuccessSignal

        from flora.artifact import RewardArtifact
        from flora.reward import EpisodeReward

        self.cfg = declare_dataclass_parameters(self, RewardNodeConfig)
        if not self.cfg.artifact:
            raise ValueError("parameter 'artifact' (path of the reward artifact) is required")
        self.shaping = EpisodeReward(RewardArtifact.load(self.cfg.artifact), self.cfg.terminate_on_success,
                                     self.cfg.confirm_success)
        self.episode: int | None = None
        self.scoring: int | None = None  # the episode whose step 0 started the shaper
        self.joined: int | None = None  # an episode joined mid-way (reported once)
        self.potentials: dict[int, object] = {}  # stamp → PotentialState waiting for its success signal
        self.successes: dict[int, bool] = {}
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(RewardState, self.cfg.flora.reward, qos)
        self.create_subscription(PotentialState, self.cfg.flora.potential, self.on_potential, qos)
        self.create_subscription(SuccessSignal, self.cfg.flora.success, self.on_success, qos)
        self.get_logger().info(f"{self.cfg.flora.potential} + {self.cfg.flora.success} → {self.cfg.flora.reward}")

    def on_potential(self, msg) -> None:
        if self.episode is not None and msg.episode < self.episode:
            return
        if msg.episode != self.episode:  # a new episode: forget what was pending from the old one
            self.episode = msg.episode
            self.potentials.clear()
        self.potentials[convert.stamp_ns_of(msg)] = msg
        self.drain()

    def on_success(self, msg) -> None:
        self.successes[convert.stamp_ns_of(msg)] = bool(msg.success)
        if len(self.successes) > 1000:  # success of frames nobody scores (e.g. before the first flow)
            for stamp in sorted(self.successes)[:500]:
                del self.successes[stamp]
        self.drain()

    def drain(self) -> None:
        """Score pending frames in stamp order while the oldest one has its success signal."""
        while self.potentials:
            stamp = min(self.potentials)
            msg = self.potentials[stamp]
            if msg.step == 0:
                del self.potentials[stamp]
                self.shaping.start(msg.potential)
                self.scoring = msg.episode
                continue
            if self.scoring != msg.episode:
                del self.potentials[stamp]
                self.successes.pop(stamp, None)
                if self.joined != msg.episode:
                    self.joined = msg.episode
                    self.get_logger().warning(
                        f"joined episode {msg.episode} at step {msg.step} without its first frame (started or "
                        "restarted mid-episode): not scoring it; scoring resumes with the next episode")
                continue
            if stamp not in self.successes:
                if not any(s > stamp for s in self.successes):
                    return  # on its way
                # Success signals come in stamp order: a later one is here, so this one was lost (e.g. sent
                # before this node's subscription matched). Skip the frame; the next is scored from the last.
                del self.potentials[stamp]
                self.get_logger().warning(f"episode {msg.episode} step {msg.step}: its success signal was lost; "
                                          "frame not scored", throttle_duration_sec=2.0)
                continue
            del self.potentials[stamp]
            success = self.successes.pop(stamp)
            if self.shaping.done:
                continue  # the episode already ended on an earlier success
            refused = self.shaping.refused
            shaped = self.shaping.step(msg.potential, success, msg.stage)  # confirms it, with confirm_success
            if self.shaping.refused > refused:
                self.get_logger().info(f"episode {msg.episode} step {msg.step}: success signal refused, the program "
                                       f"is in stage {msg.stage}, not the last ({self.shaping.final_stage})",
                                       throttle_duration_sec=2.0)
            success = shaped.env_reward > 0  # the success as counted
            self.pub.publish(convert.to_ros("flora_msgs/msg/RewardState", convert.reward_state_fields(
                reward=shaped.reward, env_reward=shaped.env_reward, local_pbrs=shaped.local,
                global_ms=shaped.global_, milestone=shaped.milestone, potential=msg.potential, stage=msg.stage,
                success=success, done=self.shaping.done, stamp_ns=stamp, episode=msg.episode, step=msg.step)))


def main() -> int:
    return run_node(RewardNode)


if __name__ == "__main__":
    raise SystemExit(main())
