"""RLPD's learner steps on a thread of their own, for realtime control (the ``learner`` node's ``trainer: thread``).

No rclpy here: the node hands it transitions and grants, the thread trains and saves.
"""

from __future__ import annotations

import copy
import queue
import threading
import time

import numpy as np

from flora.rl.transitions import Transition

__all__ = ["BackgroundTrainer"]


class BackgroundTrainer:
    """Realtime: RLPD's learner steps on a thread of their own, so a control tick never waits for one.

    The thread owns everything a learner step touches: the updates, the replay buffer (finished
    episodes' transitions are handed over through a queue) and the checkpoints. The control thread
    acts on a snapshot of the actor that the thread refreshes after every learner step; the lock
    guards that snapshot only, and is held for a copy of the actor's weights, never for an update.
    torch releases the GIL inside its kernels, so the executor's callbacks keep running meanwhile.

    Each action grants one learner step (``grant``), as in lockstep, so ``rl.utd_ratio`` keeps its
    meaning and the thread does not take a core from the perception nodes for updates nobody asked
    for. When learner steps are slower than the control rate, at most ``MAX_BACKLOG`` wait; the grants
    beyond are dropped and counted (``skipped``).
    """

    MAX_BACKLOG = 10

    def __init__(self, learner, save, log) -> None:
        import torch

        self.learner = learner
        self.save = save  # called on this thread, between learner steps
        self.log = log
        agent = learner.agent
        self.policy = copy.copy(agent)  # the agent's own act(), on a copied actor and its own noise
        self.policy.actor = copy.deepcopy(agent.actor)
        self.policy.generator = torch.Generator(device=agent.device)
        self.policy.generator.manual_seed(learner.config.seed + 11)
        self.lock = threading.Lock()
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.wake = threading.Condition()
        self.credits = 0
        self.skipped = 0
        self.updates = 0
        self.train_s = 0.0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="rlpd-trainer", daemon=True)
        self.thread.start()

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.error is not None:
            raise RuntimeError("the training thread failed") from self.error
        if self.learner.env_steps < self.learner.config.random_steps:
            return self.learner.act(obs)  # uniform: only the learner's RNG (numpy Generators lock themselves)
        with self.lock:
            return self.policy.act(obs)

    def grant(self) -> None:
        """One more learner step may run (called once per action)."""
        with self.wake:
            if self.credits >= self.MAX_BACKLOG:
                self.skipped += 1
            else:
                self.credits += 1
            self.wake.notify()

    def commit(self, transitions: list[Transition]) -> None:
        self.inbox.put(("observe", list(transitions)))
        with self.wake:
            self.wake.notify()

    def request_save(self) -> None:
        self.inbox.put(("save", None))
        with self.wake:
            self.wake.notify()

    def _drain(self) -> None:
        while True:
            try:
                kind, item = self.inbox.get_nowait()
            except queue.Empty:
                return
            if kind == "observe":
                for t in item:
                    self.learner.observe(t.obs, t.action, t.reward, t.next_obs, t.terminated, t.truncated)
            else:
                self.save()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._drain()
                with self.wake:
                    if self.credits == 0 or not self.learner.ready:
                        if not self.learner.ready:
                            self.credits = 0  # grants before learning starts lapse, as lockstep's do
                        self.wake.wait(0.05)
                        continue
                    self.credits -= 1
                start = time.monotonic()
                self.learner.train_step()
                self.train_s += time.monotonic() - start
                self.updates += 1
                with self.lock:
                    self.policy.actor.load_state_dict(self.learner.agent.actor.state_dict())
        except BaseException as exc:  # reported to the control thread, which stops the node
            self.error = exc
            self.log(f"training thread failed: {exc!r}")

    def close(self) -> None:
        """Stop after the current learner step and take in what is still queued (then the caller may save)."""
        self._stop.set()
        with self.wake:
            self.wake.notify()
        self.thread.join()
        self._drain()
