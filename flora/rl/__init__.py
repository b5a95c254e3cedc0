"""RLPD, the online learner of FLORA (paper sec. VI-B/C; Ball et al. 2023): torch, CPU by default, CUDA when present.

The boundary: algorithm, networks, buffers, demo relabelling, observation features and checkpoints
are ROS-free and usable standalone (a script, a test, a lockstep sim run). The ROS learner node is a
thin adapter that turns messages into :meth:`RLPDLearner.observe` / :meth:`RLPDLearner.act` calls
and declares its parameters from :class:`RLPDConfig`.

- :mod:`flora.rl.config`      ``RLPDConfig`` (every hyper-parameter, documented once), thread setup
- :mod:`flora.rl.networks`    ``EnsembleLinear``, ``EnsembleCritic`` (LayerNorm ensemble), ``TanhGaussianActor``
- :mod:`flora.rl.rlpd`        ``RLPDAgent``: act, update (UTD critic steps + actor + temperature), state
- :mod:`flora.rl.replay`      ``ReplayBuffer`` and ``sample_mixed`` (symmetric demo/online sampling)
- :mod:`flora.rl.demos`       ``DemoEpisode``, ``demo_buffer``: demonstrations relabelled with the learned reward
- :mod:`flora.rl.observation` ``build_observation``: proprioception + flow features (never simulator state)
- :mod:`flora.rl.actions`     ``to_physical`` / ``to_normalised``: policy action ⇄ the bridge's metres, radians, gripper
- :mod:`flora.rl.learner`     ``RLPDLearner`` (agent + buffers + RNG + counters), ``run_lockstep``
- :mod:`flora.rl.checkpoint`  ``open_run``, ``save_checkpoint``: atomic, resumable, never overwriting
"""

from flora.rl.checkpoint import ConfigMismatchError, RunExistsError, open_run, save_checkpoint
from flora.rl.config import RLPDConfig
from flora.rl.demos import DemoEpisode, demo_buffer
from flora.rl.learner import RLPDLearner, run_lockstep
from flora.rl.replay import ReplayBuffer, sample_mixed
from flora.rl.rlpd import RLPDAgent

__all__ = [
    "ConfigMismatchError",
    "DemoEpisode",
    "RLPDAgent",
    "RLPDConfig",
    "RLPDLearner",
    "ReplayBuffer",
    "RunExistsError",
    "demo_buffer",
    "open_run",
    "run_lockstep",
    "sample_mixed",
    "save_checkpoint",
]
