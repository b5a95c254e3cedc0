"""Run directories: save and resume an RLPD run (agent, both buffers, optimisers, RNG, counters, config).

Layout::

    run_dir/
      run.json                  config + obs/act dims, written when the run is created
      checkpoints/
        step_000001234/         one complete checkpoint (env step 1234)
          learner.pt            agent (networks, optimisers, temperature, torch RNGs, update counters),
                                the replay-sampling numpy RNG and the env step counter
          online.npz            the online replay buffer
          demo.npz              the demo buffer (when the run has one)
        LATEST                  the name of the newest complete checkpoint

Atomicity: a checkpoint is written into a hidden temporary directory next to its final place,
each file flushed to disk, then the directory is renamed into place and ``LATEST`` is replaced
(write ``LATEST.tmp``, ``os.replace``). A crash at any point leaves the previous checkpoint intact
and ``LATEST`` naming a complete one; leftover temporary directories are ignored and removed.

Rules of :func:`open_run`:

- ``resume=False`` into a directory that already has a checkpoint (or a ``run.json``) raises
  :class:`RunExistsError`: a run is never silently overwritten.
- ``resume=True`` loads the newest complete checkpoint; with none yet (the run died before its
  first save, or the directory is new) it starts fresh in that directory.
- A config on resume that differs from the saved one in anything but the runtime-only fields
  (threads, device) raises :class:`ConfigMismatchError` listing every differing field.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import torch

from flora.rl.config import RLPDConfig
from flora.rl.learner import RLPDLearner
from flora.rl.replay import ReplayBuffer

__all__ = [
    "RUNTIME_ONLY_FIELDS",
    "CheckpointError",
    "ConfigMismatchError",
    "RunExistsError",
    "latest_checkpoint",
    "load_checkpoint",
    "open_run",
    "save_checkpoint",
]

RUNTIME_ONLY_FIELDS = frozenset({"num_threads", "num_interop_threads", "device"})
"""Config fields that may change between a run and its resumption (they do not change what is learned)."""

_CHECKPOINTS = "checkpoints"
_LATEST = "LATEST"
_RUN_FILE = "run.json"


class CheckpointError(RuntimeError):
    """A run directory or checkpoint that cannot be used as asked; the message says why and what to do."""


class RunExistsError(CheckpointError):
    """``resume=False`` into a directory that already holds a run."""


class ConfigMismatchError(CheckpointError):
    """The config given on resume differs from the run's saved config."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _complete_checkpoints(run_dir: Path) -> list[Path]:
    """Complete checkpoint directories, oldest first (temporary ones start with '.' and are skipped)."""
    root = run_dir / _CHECKPOINTS
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_") and (p / "learner.pt").is_file()]
    return sorted(found, key=lambda p: p.name)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The newest complete checkpoint of ``run_dir`` (``LATEST``, else the highest step), or None."""
    run_dir = Path(run_dir)
    latest = run_dir / _CHECKPOINTS / _LATEST
    if latest.is_file():
        named = run_dir / _CHECKPOINTS / latest.read_text().strip()
        if (named / "learner.pt").is_file():
            return named
    complete = _complete_checkpoints(run_dir)
    return complete[-1] if complete else None


def save_checkpoint(run_dir: str | Path, learner: RLPDLearner, keep_last: int = 2) -> Path:
    """Write a complete checkpoint of ``learner`` at its current env step; keep the newest ``keep_last``.

    Saving twice at the same step replaces that step's checkpoint (atomically, as any other).
    """
    if keep_last < 1:
        raise ValueError(f"keep_last must be >= 1, got {keep_last}")
    run_dir = Path(run_dir)
    root = run_dir / _CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    if not (run_dir / _RUN_FILE).is_file():
        _write_atomic(run_dir / _RUN_FILE, json.dumps(_run_info(learner), indent=2) + "\n")
    name = f"step_{learner.env_steps:012d}"
    tmp = root / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    with open(tmp / "learner.pt", "wb") as f:
        torch.save(learner.state_dict(), f)
        f.flush()
        os.fsync(f.fileno())
    for buffer, file in ((learner.online, "online.npz"), (learner.demo, "demo.npz")):
        if buffer is not None:
            with open(tmp / file, "wb") as f:
                buffer.save(f)
                f.flush()
                os.fsync(f.fileno())
    final = root / name
    if final.exists():  # same step saved again: move the old one aside first (rename is atomic)
        old = root / f".old-{name}-{os.getpid()}"
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)
    _fsync_dir(root)
    _write_atomic(root / _LATEST, name + "\n")
    for stale in _complete_checkpoints(run_dir)[:-keep_last]:
        shutil.rmtree(stale)
    for leftover in root.glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)
    return final


def load_checkpoint(checkpoint: str | Path, learner: RLPDLearner) -> None:
    """Restore ``learner`` in place from one checkpoint directory (buffers included)."""
    checkpoint = Path(checkpoint)
    state = torch.load(checkpoint / "learner.pt", map_location=learner.agent.device, weights_only=True)
    learner.load_state_dict(state)
    learner.online.load_state_dict(_npz(checkpoint / "online.npz"))
    demo_file = checkpoint / "demo.npz"
    if demo_file.is_file():
        demo_state = _npz(demo_file)
        capacity, obs_dim, act_dim = (int(x) for x in demo_state["meta"][:3])
        learner.demo = ReplayBuffer(capacity, obs_dim, act_dim)
        learner.demo.load_state_dict(demo_state)
    elif learner.demo is not None:
        raise CheckpointError(f"{checkpoint} has no demo buffer but the learner was given one")


def open_run(
    run_dir: str | Path,
    obs_dim: int,
    act_dim: int,
    config: RLPDConfig,
    resume: bool,
    demo_buffer: ReplayBuffer | None = None,
) -> RLPDLearner:
    """The learner of the run in ``run_dir``: a new one, or the resumed newest checkpoint (rules above).

    On resume the demo buffer comes from the checkpoint (what the run trained on), not from
    ``demo_buffer``; pass the freshly relabelled one anyway so a run that never saved starts with it.
    """
    run_dir = Path(run_dir)
    run_file = run_dir / _RUN_FILE
    latest = latest_checkpoint(run_dir)
    if not resume and (latest is not None or run_file.is_file()):
        where = f"checkpoint {latest.name}" if latest is not None else _RUN_FILE
        raise RunExistsError(
            f"{run_dir} already holds a run ({where}); pass resume=True to continue it, "
            "or choose a new run directory (nothing was overwritten)"
        )
    if resume and run_file.is_file():
        _check_same_run(run_file, obs_dim, act_dim, config)
    learner = RLPDLearner(obs_dim, act_dim, config, demo_buffer)
    run_dir.mkdir(parents=True, exist_ok=True)
    if not run_file.is_file():
        _write_atomic(run_file, json.dumps(_run_info(learner), indent=2) + "\n")
    if resume and latest is not None:
        load_checkpoint(latest, learner)
    for leftover in (run_dir / _CHECKPOINTS).glob(".tmp-*"):
        shutil.rmtree(leftover, ignore_errors=True)
    return learner


def _run_info(learner: RLPDLearner) -> dict:
    return {"obs_dim": learner.obs_dim, "act_dim": learner.act_dim, "config": learner.config.to_dict()}


def _check_same_run(run_file: Path, obs_dim: int, act_dim: int, config: RLPDConfig) -> None:
    saved = json.loads(run_file.read_text())
    problems = []
    if (saved["obs_dim"], saved["act_dim"]) != (obs_dim, act_dim):
        problems.append(f"obs_dim/act_dim: saved {(saved['obs_dim'], saved['act_dim'])}, given {(obs_dim, act_dim)}")
    given = config.to_dict()
    for key in sorted(set(saved["config"]) | set(given)):
        if key in RUNTIME_ONLY_FIELDS:
            continue
        old, new = saved["config"].get(key, "<absent>"), given.get(key, "<absent>")
        if old != new:
            problems.append(f"{key}: saved {old!r}, given {new!r}")
    if problems:
        raise ConfigMismatchError(
            f"cannot resume {run_file.parent}: the config differs from the run's saved one in "
            + "; ".join(problems)
            + ". Resume with the saved config, or start a new run directory."
        )


def _npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
