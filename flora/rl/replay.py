"""Replay buffers of transitions and RLPD's symmetric (demo / online) sampling.

A transition is ``(obs, action, reward, next_obs, terminated, truncated)``:

- ``terminated``: the MDP ended (success, failure that ends the task). The TD target does not
  bootstrap from ``next_obs``.
- ``truncated``: the episode was cut (time limit, operator reset) in a state that could have gone
  on. The TD target *does* bootstrap. Storing the two flags apart is what lets the learner get this
  right (CleanRL's trap: treating a time-limit cut as terminal biases Q towards 0 at the horizon).

Buffers are numpy ring buffers (the oldest transition is overwritten when full), sampled uniformly
with replacement from a caller-owned ``numpy.random.Generator`` so that a resumed run draws the
same batches as an uninterrupted one.
"""

from __future__ import annotations

import os
from typing import Any, BinaryIO

import numpy as np

__all__ = ["TRANSITION_KEYS", "ReplayBuffer", "sample_mixed"]

TRANSITION_KEYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")
"""The keys of a sampled batch, in order."""


class ReplayBuffer:
    """A fixed-capacity ring buffer of transitions stored as float32 / bool numpy arrays."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1 or obs_dim < 1 or act_dim < 1:
            raise ValueError(f"ReplayBuffer needs positive capacity and dims, got {capacity}, {obs_dim}, {act_dim}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        # np.zeros is lazily backed by the OS: a large capacity costs memory only as it fills.
        self._data: dict[str, np.ndarray] = {
            "obs": np.zeros((capacity, obs_dim), np.float32),
            "action": np.zeros((capacity, act_dim), np.float32),
            "reward": np.zeros((capacity,), np.float32),
            "next_obs": np.zeros((capacity, obs_dim), np.float32),
            "terminated": np.zeros((capacity,), bool),
            "truncated": np.zeros((capacity,), bool),
        }
        self._next = 0  # index the next transition is written to
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool = False,
    ) -> None:
        """Store one transition (see the module docstring for the two end flags)."""
        self.add_batch(
            np.asarray(obs)[None],
            np.asarray(action)[None],
            np.asarray([reward]),
            np.asarray(next_obs)[None],
            np.asarray([terminated]),
            np.asarray([truncated]),
        )

    def add_batch(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray | None = None,
    ) -> None:
        """Store N transitions given as arrays with a leading dimension N (in order, oldest first)."""
        n = len(reward)
        batch = {
            "obs": np.asarray(obs, np.float32),
            "action": np.asarray(action, np.float32),
            "reward": np.asarray(reward, np.float32).reshape(-1),
            "next_obs": np.asarray(next_obs, np.float32),
            "terminated": np.asarray(terminated, bool).reshape(-1),
            "truncated": np.zeros(n, bool) if truncated is None else np.asarray(truncated, bool).reshape(-1),
        }
        self._check(batch, n)
        if n > self.capacity:  # only the newest `capacity` survive a ring anyway
            batch = {k: v[-self.capacity :] for k, v in batch.items()}
            n = self.capacity
        idx = (self._next + np.arange(n)) % self.capacity
        for key, value in batch.items():
            self._data[key][idx] = value
        self._next = int((self._next + n) % self.capacity)
        self._size = min(self._size + n, self.capacity)

    def _check(self, batch: dict[str, np.ndarray], n: int) -> None:
        expected = {
            "obs": (n, self.obs_dim),
            "action": (n, self.act_dim),
            "reward": (n,),
            "next_obs": (n, self.obs_dim),
            "terminated": (n,),
            "truncated": (n,),
        }
        for key, shape in expected.items():
            if batch[key].shape != shape:
                raise ValueError(f"ReplayBuffer.add: {key} has shape {batch[key].shape}, expected {shape}")
        for key in ("obs", "action", "reward", "next_obs"):
            if not np.all(np.isfinite(batch[key])):
                raise ValueError(f"ReplayBuffer.add: {key} is not finite")

    def sample_indices(self, shape: int | tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Uniform indices (with replacement) of stored transitions."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer")
        return rng.integers(0, self._size, size=shape)

    def gather(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """The transitions at ``indices`` (any shape), keyed by :data:`TRANSITION_KEYS`."""
        return {key: self._data[key][indices] for key in TRANSITION_KEYS}

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """``n`` transitions drawn uniformly with replacement."""
        return self.gather(self.sample_indices(n, rng))

    def state_dict(self) -> dict[str, Any]:
        """Arrays of the stored part plus the ring position: enough to rebuild the buffer exactly."""
        state: dict[str, Any] = {k: v[: self._size].copy() for k, v in self._data.items()}
        state["meta"] = np.array([self.capacity, self.obs_dim, self.act_dim, self._next, self._size], np.int64)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (the capacity and dims must match this buffer's)."""
        capacity, obs_dim, act_dim, next_index, size = (int(x) for x in np.asarray(state["meta"]))
        if (capacity, obs_dim, act_dim) != (self.capacity, self.obs_dim, self.act_dim):
            raise ValueError(
                f"ReplayBuffer state is for capacity/obs_dim/act_dim {(capacity, obs_dim, act_dim)}, "
                f"this buffer has {(self.capacity, self.obs_dim, self.act_dim)}"
            )
        for key in TRANSITION_KEYS:
            values = np.asarray(state[key])
            if len(values) != size:
                raise ValueError(f"ReplayBuffer state: {key} has {len(values)} rows, meta says {size}")
            self._data[key][:size] = values
        self._next, self._size = next_index, size

    def save(self, file: str | os.PathLike | BinaryIO) -> None:
        """Write :meth:`state_dict` to an uncompressed ``.npz`` (checkpoint.py makes it atomic)."""
        np.savez(file, **self.state_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayBuffer:
        """A buffer rebuilt from a file written by :meth:`save`."""
        with np.load(path) as data:
            state = {k: data[k] for k in data.files}
        capacity, obs_dim, act_dim = (int(x) for x in state["meta"][:3])
        buffer = cls(capacity, obs_dim, act_dim)
        buffer.load_state_dict(state)
        return buffer


def sample_mixed(
    online: ReplayBuffer,
    demo: ReplayBuffer | None,
    num_minibatches: int,
    batch_size: int,
    demo_fraction: float,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """RLPD's symmetric sampling: ``num_minibatches × batch_size`` transitions, each minibatch mixed.

    Every consecutive block of ``batch_size`` rows holds ``round(batch_size × demo_fraction)`` demo
    transitions and the rest online ones (demo rows first within a block).

    TRAP: drawing one big demo half and one big online half and concatenating them would make the
    first UTD minibatches all-demo and the last all-online once the learner slices the batch into
    minibatches. RLPD interleaves the halves (``combine`` in ``train_finetuning.py``:
    ``tmp[0::2] = offline; tmp[1::2] = online``); blocks are built per minibatch here for the same effect.

    Fallbacks: with no demo buffer (or an empty one) every row is online; with an empty online buffer
    every row is a demo (e.g. updates before the first online step); both empty is a ValueError.
    """
    demo_size = 0 if demo is None else len(demo)
    if len(online) == 0 and demo_size == 0:
        raise ValueError("sample_mixed: both the online and the demo buffer are empty")
    if demo_size == 0:
        n_demo = 0
    elif len(online) == 0:
        n_demo = batch_size
    else:
        n_demo = round(batch_size * demo_fraction)
    n_online = batch_size - n_demo
    parts = []
    if n_demo:
        assert demo is not None
        parts.append(demo.gather(demo.sample_indices((num_minibatches, n_demo), rng)))
    if n_online:
        parts.append(online.gather(online.sample_indices((num_minibatches, n_online), rng)))
    out = {}
    for key in TRANSITION_KEYS:
        # (num_minibatches, batch_size, ...) with each row a minibatch, then flattened in row order.
        block = np.concatenate([p[key] for p in parts], axis=1)
        out[key] = block.reshape(num_minibatches * batch_size, *block.shape[2:])
    return out
